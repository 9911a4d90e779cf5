"""Settings of a segmentation run: budget, chain selection, priors and which moves run (one frozen dataclass).

The defaults are the same for every data set and are not tuned on any data set's labels. Priors start from
NPBayesHMM's published values (ibp_mass 5, ibp_conc 1, trans_alpha 1, sticky_kappa 25, nu0 = d + 2,
S0 = 0.5 x covariance of first differences, K0 = 0.5 I); docs/segmentation.md, "Why these defaults", justifies
the move defaults.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

SELECT_RULES = ("joint", "loglik", "consensus")
BIRTH_MOVES = ("data", "prior", "none")
INIT_RULES = ("blocks", "shared")


@dataclass(frozen=True)
class SegmentationSettings:
    # budget and reproducibility
    chains: int = 15
    iterations: int = 1500
    seed: int = 0
    workers: int | None = None          # None: os.cpu_count()
    # "joint": highest collapsed joint log p(y, F, z) (docs/segmentation.md, mathematics section 4), the best
    # post-annealing sample of the best chain; "loglik": the seed paper's rule, the chain with the highest final
    # log p(y | F, eta, theta); "consensus": of `consensus_samples` post-warm-up samples kept evenly in each chain,
    # the one with the least mean matched Hamming distance to all the others (learning.segmentation.consensus).
    select: str = "joint"
    consensus_samples: int = 20
    # preprocessing and model
    smooth_radius: int = 0
    ar_order: int = 1
    ibp_mass: float = 5.0
    ibp_conc: float = 1.0
    trans_alpha: float = 1.0
    sticky_kappa: float = 25.0
    nu0_extra: float = 2.0              # nu0 = d + nu0_extra (must be > 1)
    s0_scale: float = 0.5               # S0 = s0_scale x covariance of first differences (after scaling)
    # > 0: the rows are observations in units of their own (a stroke's description), not a time series: they are
    # not rescaled (the offset only), and S0 = spread^2 (nu0 - d - 1) I, a behaviour's rows spreading by about this
    # much per channel a priori (the first differences of such rows are steps between behaviours, not within one)
    behaviour_spread: float = 0.0
    k0_scale: float = 0.5               # K0 = k0_scale x I over the lagged values
    # affine emissions y_t = A x_t + b + e_t: a move at a velocity, or towards a point, is one behaviour wherever it
    # happens; b ~ N(0, Sigma / k0_intercept) given Sigma
    intercept: bool = False
    k0_intercept: float = 0.5
    # durations: a run of one behaviour lasts at least this many steps (1: the ordinary HMM), part of the model (the
    # hmm module's expanded chain), so short pauses and the ends of moves cannot become segments of their own
    min_duration: int = 1
    # hyperparameter moves (docs/segmentation.md, mathematics section 3 step 4) and their Gamma(shape, rate) hyperpriors
    sample_ibp_mass: bool = True
    sample_ibp_conc: bool = False
    sample_trans_alpha: bool = True
    sample_sticky_kappa: bool = True
    ibp_mass_prior: tuple[float, float] = (1.0, 0.2)
    ibp_conc_prior: tuple[float, float] = (1.0, 1.0)
    trans_alpha_prior: tuple[float, float] = (1.0, 1.0)
    sticky_kappa_prior: tuple[float, float] = (1.0, 0.04)
    hyper_step: float = 0.3             # random-walk step on the log scale
    # moves
    flips: bool = True                  # shared-feature Metropolis-Hastings flips
    births: str = "data"                # "data": collapsed data-driven birth/death; "prior": the seed paper's
    births_per_series: int = 1          # birth/death proposals per series per iteration
    window_min: int = 15
    window_max: int = 100
    split_merge: int = 3                # split-merge proposals per iteration (0: off)
    anneal_iterations: int = 0          # 1/T_s goes 0 -> 1 over these first iterations
    # likelihood tempering: the chain targets p(F, z, eta, theta) p(y | z, theta)^beta with beta rising geometrically
    # from temper_start to exactly 1 over the first temper_fraction of the iterations (0: off; a resumed run is
    # never tempered again). Weak data first let few, long behaviours shared across series form; the detail comes
    # as beta rises (docs/segmentation.md gives the evidence).
    temper_fraction: float = 1.0 / 3.0
    temper_start: float = 0.1
    init: str = "shared"                # "blocks": init_blocks contiguous unique features per series; "shared"
    init_blocks: int = 2

    def __post_init__(self) -> None:
        def need(cond: bool, what: str) -> None:
            if not cond:
                raise ValueError(f"segmentation settings: {what}")
        need(isinstance(self.chains, int) and self.chains >= 1, f"chains must be >= 1 (got {self.chains})")
        need(isinstance(self.iterations, int) and self.iterations >= 1,
             f"iterations must be >= 1 (got {self.iterations})")
        need(self.workers is None or (isinstance(self.workers, int) and self.workers >= 1),
             f"workers must be >= 1 or None (got {self.workers})")
        need(self.select in SELECT_RULES, f"select must be one of {', '.join(SELECT_RULES)} (got {self.select!r})")
        need(self.births in BIRTH_MOVES, f"births must be one of {', '.join(BIRTH_MOVES)} (got {self.births!r})")
        need(self.init in INIT_RULES, f"init must be one of {', '.join(INIT_RULES)} (got {self.init!r})")
        need(isinstance(self.smooth_radius, int) and self.smooth_radius >= 0,
             f"smooth radius must be an integer >= 0 (got {self.smooth_radius})")
        need(isinstance(self.ar_order, int) and self.ar_order >= 0, f"ar_order must be >= 0 (got {self.ar_order})")
        need(self.ar_order >= 1 or self.intercept, "ar_order 0 needs the intercept (a mixture: y_t = b + e_t)")
        need(isinstance(self.min_duration, int) and self.min_duration >= 1,
             f"min_duration must be an integer >= 1 (got {self.min_duration})")
        for name in ("ibp_mass", "ibp_conc", "trans_alpha", "s0_scale", "k0_scale", "k0_intercept", "hyper_step"):
            need(getattr(self, name) > 0, f"{name} must be > 0 (got {getattr(self, name)})")
        need(self.sticky_kappa >= 0, f"sticky_kappa must be >= 0 (got {self.sticky_kappa})")
        need(self.behaviour_spread >= 0, f"behaviour_spread must be >= 0 (got {self.behaviour_spread})")
        need(self.nu0_extra > 1, f"nu0_extra must be > 1 so that E[Sigma] exists (got {self.nu0_extra})")
        need(1 <= self.window_min <= self.window_max, "need 1 <= window_min <= window_max")
        need(self.split_merge >= 0 and self.births_per_series >= 0 and self.anneal_iterations >= 0,
             "move counts must be >= 0")
        need(self.init_blocks >= 1, "init_blocks must be >= 1")
        need(isinstance(self.consensus_samples, int) and not isinstance(self.consensus_samples, bool)
             and self.consensus_samples >= 1,
             f"consensus_samples must be an integer >= 1 (got {self.consensus_samples})")
        need(0.0 <= self.temper_fraction < 1.0, f"temper_fraction must be in [0, 1) (got {self.temper_fraction})")
        need(0.0 < self.temper_start <= 1.0, f"temper_start must be in (0, 1] (got {self.temper_start})")
        need(self.temper_iterations < self.iterations,
             f"temper_fraction {self.temper_fraction} would temper all {self.iterations} iterations")

    @property
    def temper_iterations(self) -> int:
        return int(round(self.temper_fraction * self.iterations))

    @property
    def warmup_iterations(self) -> int:
        """Iterations before the chain targets the posterior itself (annealing and tempering over): only samples
        after them are selected and reported."""
        return max(self.anneal_iterations, self.temper_iterations)

    def to_dict(self) -> dict:
        out = asdict(self)
        for f in fields(self):
            if isinstance(out[f.name], tuple):
                out[f.name] = list(out[f.name])
        return out
