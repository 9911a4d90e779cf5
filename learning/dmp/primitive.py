"""What `DMP` and `CartesianDMP` share: learning from demonstrations, rollouts, the closed-loop step, save/load.

A primitive has n_lin linear channels and optionally one unit-quaternion orientation, all driven by one phase
(canonical.py), so that pose and fingers stay in step. The equations are in transformation.py (integration),
forcing.py (forcing term, LWR) and canonical.py (phase, gate, phase stopping).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from learning.dmp import arguments, canonical, forcing, io, quaternion, transformation


#: A demonstration teaches the travel profile only if its travel is at least this share of its path's length.
TRAVEL_STRAIGHTNESS = 0.5


class NotFittedError(RuntimeError):
    """A primitive was used before `fit` or `fit_many` gave it a demonstration."""


@dataclass(frozen=True)
class FitResidual:
    """How well the learned primitive represents its demonstrations (returned by `fit`/`fit_many`, also kept as
    the primitive's `fit_residual`).

    channels: the names of rmse's columns: DMP: "y0".."y{n-1}"; CartesianDMP: "x", "y", "z", "orientation",
        "extra0".. (the orientation column is the rotation angle, rad).
    rmse: (n_demos, len(channels)): root-mean-square error of a rollout from each demonstration's own start,
        goal and duration, on its own time grid, against that demonstration (units of the data; rad).
    forcing_rms: (n_forcing,): RMS of the target minus the learned forcing term over all samples (units of the
        data: the forcing term is scaled by K like the spring).
    """

    channels: tuple[str, ...]
    rmse: np.ndarray
    forcing_rms: np.ndarray


class MovementPrimitive:
    """Base of DMP and CartesianDMP (use those)."""

    _kind: str = ""
    _size_field: str = ""   # the constructor argument that sets the number of channels (n_dims, n_extra)

    def __init__(self, n_lin: int, with_orientation: bool, n_basis, K, D, phase_stop_gain,
                 travel_floor: float | None = None, turn_floor: float | None = None):
        self._n_basis = arguments.count(n_basis, "n_basis", 2)
        self.K = arguments.positive(K, "K")
        self.D = arguments.positive(D, "D")
        if isinstance(phase_stop_gain, bool) or not isinstance(phase_stop_gain, (int, float)) or not (
            math.isfinite(phase_stop_gain) and phase_stop_gain >= 0.0
        ):
            raise ValueError(f"phase_stop_gain: must be a finite number >= 0, got {phase_stop_gain!r}")
        self.phase_stop_gain = float(phase_stop_gain)
        self._n_lin = n_lin
        self._quat_col = 3 if with_orientation else -1
        self._n_columns = n_lin + (4 if with_orientation else 0)
        self._n_velocity_columns = n_lin + (3 if with_orientation else 0)
        self._n_forcing = n_lin + (3 if with_orientation else 0)
        columns = np.arange(self._n_columns)
        if with_orientation:
            self._lin_columns = np.concatenate([columns[:3], columns[7:]])
        else:
            self._lin_columns = columns
        self._use_format(io.FORMAT_VERSION)
        self._weights: np.ndarray | None = None
        # The travel profile (see _fit) is learned on the position (the first three columns) of a CartesianDMP,
        # from demonstrations travelling at least travel_floor; None: not learned (DMP, Pastor's term alone).
        self._travel_floor = travel_floor
        self._travel_dims = 3 if travel_floor is not None else 0
        self._travel_profile = np.zeros(self._n_basis)
        # The orientation's counterpart (format 4): the part of its forcing term that scales with the turn from
        # start to goal, learned from demonstrations turning at least turn_floor (rad).
        self._turn_floor = turn_floor if with_orientation else None
        self._turn_profile = np.zeros(self._n_basis)
        self._run_weights: np.ndarray | None = None
        self._demo_start: np.ndarray | None = None
        self._demo_goal: np.ndarray | None = None
        self._demo_duration: float | None = None
        self._demo_time: np.ndarray | None = None
        self.fit_residual: FitResidual | None = None
        self._state: np.ndarray | None = None
        self._params: np.ndarray | None = None
        self._no_measurement = np.zeros(self._n_columns)

    def _use_format(self, version: int) -> None:
        """The basis functions of file format `version` (io.py); save() then writes that version."""
        self._format_version = version
        width_factor = forcing.WIDTH_FACTOR_V1 if version == 1 else forcing.WIDTH_FACTOR
        self._centres, self._widths = forcing.basis(self._n_basis, width_factor)

    # ----------------------------------------------------------------------------------------- description
    @property
    def n_basis(self) -> int:
        return self._n_basis

    @property
    def n_columns(self) -> int:
        """Position columns of Y, start, goal, rollouts and step's y."""
        return self._n_columns

    @property
    def weights(self) -> np.ndarray:
        """Forcing-term weights (n_forcing, n_basis): a copy."""
        self._require_fitted()
        return self._weights.copy()

    @property
    def travel_profile(self) -> np.ndarray:
        """The travel profile's weights (n_basis,): the part of the position's forcing term that scales with the
        travel, goal - start (zeros for a DMP and a primitive loaded from a file before format version 3)."""
        self._require_fitted()
        return self._travel_profile.copy()

    @property
    def turn_profile(self) -> np.ndarray:
        """The orientation's travel profile (n_basis,): the part of its forcing term that scales with the turn from
        start to goal (zeros for a DMP and a primitive loaded from a file before format version 4)."""
        self._require_fitted()
        return self._turn_profile.copy()

    @property
    def demo_start(self) -> np.ndarray:
        """The demonstration's start (the mean over fit_many's demonstrations)."""
        self._require_fitted()
        return self._demo_start.copy()

    @property
    def demo_goal(self) -> np.ndarray:
        """The demonstration's goal, its last sample (the mean over fit_many's demonstrations)."""
        self._require_fitted()
        return self._demo_goal.copy()

    @property
    def demo_duration(self) -> float:
        """The demonstration's duration t[-1] - t[0] in s (the mean over fit_many's demonstrations)."""
        self._require_fitted()
        return self._demo_duration

    @property
    def demo_time(self) -> np.ndarray:
        """The demonstration's time grid from 0 to demo_duration (rollout's grid with dt=None, tau=None)."""
        self._require_fitted()
        return self._demo_time.copy()

    # ---------------------------------------------------------------------------------------------- learning
    def fit(self, t, Y) -> FitResidual:
        """Learn from one demonstration: t (N,) s, strictly increasing; Y (N, n_columns). N >= n_basis."""
        return self._fit([(t, Y)], ("t", "Y"))

    def fit_many(self, demonstrations) -> FitResidual:
        """Learn one set of weights from several demonstrations [(t1, Y1), (t2, Y2), ...] of the same primitive.

        Each is time-normalised by its own duration (its phase runs 1 -> s(tau) over its own 0..tau) and gives
        target forcing terms from its own start and goal; one LWR fit over all samples gives the weights.
        The demonstration start, goal and duration become the means; the time grid the first demonstration's,
        stretched to the mean duration."""
        try:
            demonstrations = list(demonstrations)
        except TypeError:
            raise ValueError("demonstrations: expected a sequence of (t, Y) pairs") from None
        if not demonstrations:
            raise ValueError("demonstrations: empty, expected at least one (t, Y) pair")
        return self._fit(demonstrations, None)

    def _fit(self, demonstrations, names) -> FitResidual:
        checked = []
        for k, pair in enumerate(demonstrations):
            t_name, y_name = names if names else (f"demonstrations[{k}].t", f"demonstrations[{k}].Y")
            if names is None and (not isinstance(pair, (tuple, list)) or len(pair) != 2):
                raise ValueError(f"demonstrations[{k}]: expected a (t, Y) pair, got {type(pair).__name__}")
            t = arguments.time_grid(pair[0], t_name, self._n_basis)
            Y = arguments.finite_array(pair[1], y_name, (t.shape[0], self._n_columns))
            checked.append((t - t[0], self._positions(Y, y_name)))
        phases, targets = [], []
        for t, Y in checked:
            s, F = self._forcing_targets(t, Y)
            phases.append(s)
            targets.append(F)
        self._use_format(io.FORMAT_VERSION)  # a primitive loaded from a version-1 file moves to today's basis
        Ys = [Y for _, Y in checked]
        self._travel_profile = self._fit_travel_profile(phases, targets, Ys)
        self._turn_profile = self._fit_turn_profile(phases, targets, Ys)
        s = np.concatenate(phases)
        F = np.concatenate(targets)
        along = self._along_travel(phases, Ys)
        weights, fitted = forcing.fit_weights(s, F - along, self._centres, self._widths)
        fitted += along
        self._weights = weights
        durations = np.array([t[-1] for t, _ in checked])
        self._demo_duration = float(durations.mean())
        self._demo_start = self._mean_positions(np.array([Y[0] for _, Y in checked]))
        self._demo_goal = self._mean_positions(np.array([Y[-1] for _, Y in checked]))
        grid = checked[0][0] * (self._demo_duration / checked[0][0][-1])
        grid[-1] = self._demo_duration
        self._demo_time = grid
        rmse = np.array([self._reproduction_rmse(t, Y) for t, Y in checked])
        self.fit_residual = FitResidual(
            channels=self._channel_names(), rmse=rmse, forcing_rms=np.sqrt(np.mean((F - fitted) ** 2, axis=0))
        )
        self._state = None
        return self.fit_residual

    def _fit_travel_profile(self, phases, targets, Ys) -> np.ndarray:
        """The travel profile a(s): where a primitive moves by d = goal - start, its position's forcing term is
        d a(s) + b(s). Fitted first, on the component of each target along its own travel divided by the travel's
        length (demonstrations travelling at least the floor); the weights then fit b on what is left. A straight
        move of any length in any direction is then a alone, and replays straight towards any goal; Pastor's
        forcing term alone, fitted on moves of other lengths or headings, bends it. Only moves that mostly go where
        they end (travel at least TRAVEL_STRAIGHTNESS of the path's length) teach it: an out-and-back motion's shape
        does not grow with its small net travel."""
        n = self._travel_dims
        if not n:
            return np.zeros(self._n_basis)
        picked = []
        for s, F, Y in zip(phases, targets, Ys):
            travel = Y[-1, :n] - Y[0, :n]
            length = float(np.sum(np.linalg.norm(np.diff(Y[:, :n], axis=0), axis=1)))
            distance = float(np.linalg.norm(travel))
            if distance >= self._travel_floor and distance >= TRAVEL_STRAIGHTNESS * length:
                picked.append((s, F[:, :n] @ travel / distance**2))
        if not picked:
            return np.zeros(self._n_basis)
        s = np.concatenate([p[0] for p in picked])
        along = np.concatenate([p[1] for p in picked])
        weights, _ = forcing.fit_weights(s, along[:, None], self._centres, self._widths)
        return weights[0].copy()

    def _fit_turn_profile(self, phases, targets, Ys) -> np.ndarray:
        """The orientation's travel profile, as `_fit_travel_profile` with the turn r = 2 log(g * conj(q0)) in place
        of d, from demonstrations turning at least the turn floor and mostly one way (a net turn at least
        TRAVEL_STRAIGHTNESS of the angle turned along the way). Without it a long step's orientation lags its
        goal at tau wherever the turn differs from the demonstrations', and settles for seconds after."""
        if self._turn_floor is None:
            return np.zeros(self._n_basis)
        rot = slice(self._n_lin, self._n_lin + 3)
        picked = []
        for s, F, Y in zip(phases, targets, Ys):
            turn = self._turn(Y[0], Y[-1])
            angle = float(np.linalg.norm(turn))
            steps = quaternion.rotation_vectors_between(Y[1:, 3:7], Y[:-1, 3:7])
            along_path = float(np.sum(np.linalg.norm(steps, axis=1)))
            if angle >= self._turn_floor and angle >= TRAVEL_STRAIGHTNESS * along_path:
                picked.append((s, F[:, rot] @ turn / angle**2))
        if not picked:
            return np.zeros(self._n_basis)
        weights, _ = forcing.fit_weights(np.concatenate([p[0] for p in picked]),
                                         np.concatenate([p[1] for p in picked])[:, None], self._centres, self._widths)
        return weights[0].copy()

    def _turn(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The world-frame rotation vector from the start's orientation to the goal's (rad)."""
        return quaternion.rotation_vectors_between(goal[3:7], np.asarray(start[3:7], dtype=float)[None])[0]

    def _along_travel(self, phases, Ys) -> np.ndarray:
        """d a(s) and r a_turn(s) at every sample of the demonstrations (N, n_forcing), zero in the other
        columns."""
        out = np.zeros((sum(s.shape[0] for s in phases), self._n_forcing))
        n = self._travel_dims
        rot = slice(self._n_lin, self._n_lin + 3)
        row = 0
        for s, Y in zip(phases, Ys):
            design = forcing.design_matrix(s, self._centres, self._widths)
            if n and np.any(self._travel_profile):
                out[row:row + s.shape[0], :n] = (design @ self._travel_profile)[:, None] * (Y[-1, :n] - Y[0, :n])
            if np.any(self._turn_profile):
                out[row:row + s.shape[0], rot] = (design @ self._turn_profile)[:, None] * self._turn(Y[0], Y[-1])
            row += s.shape[0]
        return out

    def _forcing_weights(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The forcing term's weights for a motion from start to goal: b, plus the travel times a on the
        position and the turn times a_turn on the orientation."""
        n = self._travel_dims
        travel = n and np.any(self._travel_profile)
        turn = np.any(self._turn_profile)
        if not travel and not turn:
            return self._weights
        weights = self._weights.copy()
        if travel:
            weights[:n] += np.outer(goal[:n] - start[:n], self._travel_profile)
        if turn:
            weights[self._n_lin:self._n_lin + 3] += np.outer(self._turn(start, goal), self._turn_profile)
        return weights

    def _forcing_targets(self, t: np.ndarray, Y: np.ndarray):
        """Phase and target forcing term at every sample of one demonstration (t from 0), Pastor Eq. 6:
        f_target = (tau v' + D v) / K - (g - x) + (g - x0) gate(s), v = tau x' (and the orientation analogue
        with 2 log(g * conj(q)) in place of g - x and eta = tau omega in place of v)."""
        tau = t[-1]
        s = np.exp(-canonical.ALPHA * t / tau)
        xi = forcing.gate_rows(s)
        K, D = self.K, self.D
        lin = Y[:, self._lin_columns]
        x0, g = lin[0], lin[-1]
        xd = np.gradient(lin, t, axis=0)
        xdd = np.gradient(xd, t, axis=0)
        F_lin = (tau * tau * xdd + D * tau * xd) / K - (g - lin) + (g - x0) * xi[:, None]
        if self._quat_col < 0:
            return s, F_lin
        Q = Y[:, 3:7]
        omega = quaternion.angular_velocity(t, Q)
        omega_d = np.gradient(omega, t, axis=0)
        error = quaternion.rotation_vectors_between(Q[-1], Q)
        error0 = error[0]
        F_rot = (tau * tau * omega_d + D * tau * omega) / K - error + error0 * xi[:, None]
        return s, np.concatenate([F_lin, F_rot], axis=1)

    def _reproduction_rmse(self, t: np.ndarray, Y: np.ndarray) -> np.ndarray:
        Yr = self._run(t, Y[0], Y[-1], t[-1])
        lin = np.sqrt(np.mean((Yr[:, self._lin_columns] - Y[:, self._lin_columns]) ** 2, axis=0))
        if self._quat_col < 0:
            return lin
        angle = np.linalg.norm(quaternion.rotation_vectors_between(Y[:, 3:7], Yr[:, 3:7]), axis=1)
        return np.concatenate([lin[:3], [np.sqrt(np.mean(angle**2))], lin[3:]])

    # ---------------------------------------------------------------------------------------------- rollout
    def rollout(self, start=None, goal=None, tau=None, dt=None, *, start_velocity=None):
        """Open-loop trajectory (t (M,), Y (M, n_columns)) from start to goal over duration tau.

        Defaults: the demonstration's start, goal and duration. dt=None: the demonstration's time grid scaled by
        tau / demo_duration (M = N); otherwise a uniform grid 0..tau of round(tau / dt) + 1 samples (dt <= tau).
        start_velocity (velocity columns, as step's yd): for a motion that starts moving; default at rest.
        """
        self._require_fitted()
        start = self._demo_start if start is None else self._position(start, "start")
        goal = self._demo_goal if goal is None else self._position(goal, "goal")
        tau = self._demo_duration if tau is None else arguments.positive(tau, "tau")
        velocity = self._velocity(start_velocity)
        if dt is None:
            grid = self._demo_time * (tau / self._demo_duration)
            grid[-1] = tau
        else:
            dt = arguments.positive(dt, "dt")
            if dt > tau:
                raise ValueError(f"dt: {dt!r} s is longer than tau = {tau!r} s")
            grid = np.linspace(0.0, tau, int(round(tau / dt)) + 1)
        return grid, self._run(grid, start, goal, tau, velocity)

    def _run(self, grid, start, goal, tau, velocity=None) -> np.ndarray:
        state, params = self._initial_state(start, goal, tau, velocity)
        Y = np.empty((grid.shape[0], self._n_columns))
        transformation.rollout(
            grid, state, params, self._forcing_weights(start, goal), self._centres, self._widths, self._quat_col, Y
        )
        return Y

    def _initial_state(self, start, goal, tau, velocity=None):
        """state and params arrays (transformation.py); velocity in step's yd columns, None: at rest."""
        if velocity is None:
            velocity = np.zeros(self._n_velocity_columns)
        if self._quat_col >= 0:
            lin_velocity = np.concatenate([velocity[:3], velocity[6:]])
        else:
            lin_velocity = velocity
        lin_start = start[self._lin_columns]
        lin_goal = goal[self._lin_columns]
        state = [[0.0, 1.0], lin_start, tau * lin_velocity]  # v = tau x'
        params = [[self.K, self.D, tau, self.phase_stop_gain], lin_goal, lin_start]
        if self._quat_col >= 0:
            state += [start[3:7], tau * velocity[3:6]]  # eta = tau omega
            params += [goal[3:7], start[3:7]]
        return np.concatenate(state), np.concatenate(params)

    def _velocity(self, value) -> np.ndarray | None:
        if value is None:
            return None
        return arguments.finite_array(value, "start_velocity", (self._n_velocity_columns,))

    # ------------------------------------------------------------------------------------------ closed loop
    def reset(self, start=None, goal=None, tau=None, *, start_velocity=None) -> None:
        """Start a closed-loop execution at `start` (the arm's current state) towards `goal` over tau
        (defaults: the demonstration's), at rest or with start_velocity (as step's yd)."""
        self._require_fitted()
        start = self._demo_start if start is None else self._position(start, "start")
        goal = self._demo_goal if goal is None else self._position(goal, "goal")
        tau = self._demo_duration if tau is None else arguments.positive(tau, "tau")
        velocity = self._velocity(start_velocity)
        self._start = start
        self._goal = goal
        self._tau = tau
        self._state, self._params = self._initial_state(start, goal, tau, velocity)
        self._run_weights = self._forcing_weights(start, goal)

    def step(self, dt, y_measured=None) -> tuple[np.ndarray, np.ndarray]:
        """Integrate one dt (s) from the current state; returns (y (n_columns,), yd (n_velocity_columns,)).

        y_measured (n_columns,), the arm's measured position, slows the phase while the arm lags the DMP
        (phase stopping, canonical.py). Without reset() first, it starts from the demonstration's defaults."""
        if self._state is None:
            self.reset()
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
            raise ValueError(f"dt: expected a number, got {dt!r}")
        dt = float(dt)
        if not 0.0 < dt < math.inf:
            raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
        if y_measured is None:
            measured, has_measured = self._no_measurement, False
        else:
            measured = np.asarray(y_measured, dtype=np.float64)
            if measured.shape != (self._n_columns,):
                raise ValueError(f"y_measured: shape {measured.shape}, expected ({self._n_columns},)")
            has_measured = True
        y = np.empty(self._n_columns)
        yd = np.empty(self._n_velocity_columns)
        code = transformation.step(
            self._state, self._params, self._run_weights, self._centres, self._widths, dt, measured, has_measured,
            self._quat_col, y, yd,
        )
        if code == transformation.MEASURED_NOT_FINITE:
            bad = int(np.flatnonzero(~np.isfinite(measured))[0])
            raise ValueError(f"y_measured: element {bad} is not finite ({measured[bad]!r})")
        if code == transformation.MEASURED_NOT_UNIT:
            arguments.unit_quaternions(measured[3:7], "y_measured", 3, quaternion.UNIT_NORM_TOLERANCE)
        return y, yd

    @property
    def start(self) -> np.ndarray:
        """The current execution's start (reset's; before any reset, the demonstration's)."""
        return (self._start if self._state is not None else self.demo_start).copy()

    @property
    def tau(self) -> float:
        """The current execution's duration (reset's; before any reset, the demonstration's)."""
        return self._tau if self._state is not None else self.demo_duration

    @property
    def goal(self) -> np.ndarray:
        """The current execution's goal (reset's or the last one set; before any reset, the demonstration's)."""
        return (self._goal if self._state is not None else self.demo_goal).copy()

    @goal.setter
    def goal(self, new_goal) -> None:
        """Move the goal of the running execution; it takes effect at the next step (position and velocity stay
        continuous). Before any reset it resets with the demonstration's start and duration first."""
        goal = self._position(new_goal, "goal")
        if self._state is None:
            self.reset()
        self._goal = goal
        self._run_weights = self._forcing_weights(self._start, goal)
        self._params[transformation.P_VECTORS : transformation.P_VECTORS + self._n_lin] = goal[self._lin_columns]
        if self._quat_col >= 0:
            i = transformation.P_VECTORS + 2 * self._n_lin
            self._params[i : i + 4] = goal[3:7]

    @property
    def phase(self) -> float:
        """The current execution's phase s (1 at reset, s(tau) = 0.01 at tau without phase stopping)."""
        return float(self._state[transformation.S_PHASE]) if self._state is not None else 1.0

    @property
    def time(self) -> float:
        """Seconds integrated since reset."""
        return float(self._state[transformation.S_TIME]) if self._state is not None else 0.0

    # ------------------------------------------------------------------------------------------------ files
    def save(self, path) -> None:
        """Write the learned primitive to a JSON file (io.py: format version, exact floats)."""
        self._require_fitted()
        io.write(path, self._kind, self._record(), self._format_version)

    @classmethod
    def load(cls, path):
        """Read a primitive written by save(); its rollouts equal the saved one's exactly."""
        record = io.read(path, cls._kind)
        return cls._from_record(record, str(path))

    def to_bytes(self) -> bytes:
        """The bytes save() writes (for a primitive stored inside another file, such as the library)."""
        self._require_fitted()
        return io.encode(self._kind, self._record(), self._format_version)

    @classmethod
    def from_bytes(cls, data: bytes, where: str = "DMP bytes"):
        """Read what to_bytes() (or save()) wrote; errors name `where`."""
        return cls._from_record(io.decode(bytes(data), cls._kind, where), where)

    def _record(self) -> dict:
        r = self.fit_residual
        return {
            "n_basis": self._n_basis,
            "K": self.K,
            "D": self.D,
            "phase_stop_gain": self.phase_stop_gain,
            "weights": self._weights.tolist(),
            **({"travel_profile": self._travel_profile.tolist()}
               if self._travel_dims and self._format_version >= 3 else {}),
            **({"turn_profile": self._turn_profile.tolist()}
               if self._turn_floor is not None and self._format_version >= 4 else {}),
            "demo_start": self._demo_start.tolist(),
            "demo_goal": self._demo_goal.tolist(),
            "demo_duration": self._demo_duration,
            "demo_time": self._demo_time.tolist(),
            "fit_residual": {
                "channels": list(r.channels),
                "rmse": r.rmse.tolist(),
                "forcing_rms": r.forcing_rms.tolist(),
            },
        }

    def _restore(self, record: dict, where: str) -> None:
        field = io.field
        self._weights = arguments.finite_array(
            field(record, "weights", where), f"{where}: weights", (self._n_forcing, self._n_basis)
        )
        self._travel_profile = np.zeros(self._n_basis)
        if self._travel_dims and self._format_version >= 3:
            self._travel_profile = arguments.finite_array(
                field(record, "travel_profile", where), f"{where}: travel_profile", (self._n_basis,)
            )
        self._turn_profile = np.zeros(self._n_basis)
        if self._turn_floor is not None and self._format_version >= 4:
            self._turn_profile = arguments.finite_array(
                field(record, "turn_profile", where), f"{where}: turn_profile", (self._n_basis,)
            )
        self._demo_start = self._position(field(record, "demo_start", where), f"{where}: demo_start")
        self._demo_goal = self._position(field(record, "demo_goal", where), f"{where}: demo_goal")
        self._demo_duration = arguments.positive(field(record, "demo_duration", where), f"{where}: demo_duration")
        self._demo_time = arguments.time_grid(field(record, "demo_time", where), f"{where}: demo_time", 2)
        if self._demo_time[0] != 0.0 or self._demo_time[-1] != self._demo_duration:
            raise ValueError(f"{where}: demo_time must run from 0 to demo_duration")
        residual = field(record, "fit_residual", where)
        channels = tuple(field(residual, "channels", where))
        self.fit_residual = FitResidual(
            channels=channels,
            rmse=arguments.finite_array(field(residual, "rmse", where), f"{where}: fit_residual.rmse",
                                        (None, len(channels))),
            forcing_rms=arguments.finite_array(field(residual, "forcing_rms", where),
                                               f"{where}: fit_residual.forcing_rms", (self._n_forcing,)),
        )

    # --------------------------------------------------------------------------------------------- helpers
    def _require_fitted(self) -> None:
        if self._weights is None:
            raise NotFittedError(f"{type(self).__name__} has no demonstration yet: call fit or fit_many first")

    def _position(self, value, name: str) -> np.ndarray:
        """One position (n_columns,): finite, with a unit quaternion (renormalised)."""
        y = arguments.finite_array(value, name, (self._n_columns,))
        if self._quat_col >= 0:
            y[3:7] = arguments.unit_quaternions(y[3:7], name, 3, quaternion.UNIT_NORM_TOLERANCE)
        return y

    def _positions(self, Y: np.ndarray, name: str) -> np.ndarray:
        """Rows of positions (already finite and shaped): unit quaternions normalised and made sign-continuous."""
        if self._quat_col < 0:
            return Y
        Y = Y.copy()
        Q = arguments.unit_quaternions(Y[:, 3:7], name, 3, quaternion.UNIT_NORM_TOLERANCE)
        Y[:, 3:7] = quaternion.sign_continuous(Q)
        return Y

    def _mean_positions(self, rows: np.ndarray) -> np.ndarray:
        mean = rows.mean(axis=0)
        if self._quat_col >= 0:
            mean[3:7] = quaternion.mean_orientation(rows[:, 3:7])
        return mean

    def _channel_names(self) -> tuple[str, ...]:
        raise NotImplementedError

    @classmethod
    def _from_record(cls, record: dict, where: str):
        """Rebuild a saved primitive: the constructor from the record's shape fields, then the learned state."""
        try:
            fields = {name: io.field(record, name, where) for name in (cls._size_field, "n_basis", "K", "D")}
            dmp = cls(**fields, phase_stop_gain=io.field(record, "phase_stop_gain", where))
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        dmp._use_format(record["format_version"])
        dmp._restore(record, where)
        return dmp


__all__ = ["FitResidual", "MovementPrimitive", "NotFittedError"]
