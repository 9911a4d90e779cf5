"""`wmra serve`: the controller service that owns the arm (control loop, safety filter, zenoh API, telemetry)."""

from __future__ import annotations

import dataclasses
import gc
import logging
import os
import signal
import sys
import time

log = logging.getLogger("wmra.serve")


def register(sub, common) -> None:
    p = sub.add_parser("serve", parents=[common], help="run the controller service (owns the arm)",
                       description=__doc__.splitlines()[0])
    p.add_argument("--driver", metavar="NAME", help="arm driver: sim (default), kinova, or a plug-in")
    p.add_argument("--transport", metavar="NAME",
                   help="Kinova driver transport: usb, can, or emulator (an emulated JACO inside the service)")
    p.add_argument("--listen", metavar="ENDPOINT", action="append",
                   help="zenoh endpoint to listen on (default tcp/127.0.0.1:7447; repeatable)")
    p.add_argument("--arm", metavar="NAME", help="arm name: keys live under wmra/<arm>/ (default jaco)")
    p.add_argument("--rrd", metavar="PATH",
                   help="write exactly this rerun .rrd file ('' none; default: a new timestamped one per start in "
                        "[telemetry] rrd_dir)")
    p.add_argument("--viewer", metavar="127.0.0.1:PORT",
                   help="also stream telemetry to a rerun viewer on this loopback address")
    p.add_argument("--scene", choices=("drinking", "pouring"),
                   help="the simulated arm in one of `wmra demo`'s scenes, its objects where the demo puts them "
                        "([sim] scene)")
    p.add_argument("--spot", type=int, metavar="N",
                   help="with --scene: the bottle at the scene's spot N (1.. the demonstrated spots, the last one "
                        "the demo's new spot; default the new spot)")
    p.add_argument("--library", metavar="LIB", help="the task library to replay from ([replay] library)")
    p.set_defaults(func=run)


def driver_options(config, name: str) -> dict:
    """A driver's options: the configuration table named after it ([sim], [kinova]), if there is one."""
    section = getattr(config.settings, name, None)
    return dataclasses.asdict(section) if dataclasses.is_dataclass(section) else {}


SIGNAL_POLL_S = 0.05


def run(args, config) -> int:
    from controller.service import ControllerService
    from drivers.registry import create_driver

    name = args.driver or config.settings.driver.name
    if args.transport:
        if name != "kinova":
            raise ValueError(f"--transport is an option of the kinova driver, not of {name!r}")
        config.override("kinova.transport", args.transport)
    scene = spot = None
    if args.spot is not None and not args.scene:
        raise ValueError("--spot N places the bottle of a --scene: give the scene too")
    if args.scene:
        from controller.experiments.scenes import scene_named, spot_xy_m

        if name != "sim":
            raise ValueError(f"--scene arranges the simulated arm's world; the {name!r} driver has none")
        scene = scene_named(args.scene)
        spot = spot_xy_m(scene, args.spot if args.spot is not None else len(scene.demo_spots_xy_m) + 1)
        config.override("sim.scene", args.scene)
    if args.library:
        config.override("replay.library", args.library)
    driver = create_driver(name, **driver_options(config, name))
    service = ControllerService(config, driver, listen=args.listen, arm=args.arm, rrd=args.rrd, viewer=args.viewer)
    received: list[str] = []  # the signal's name, for the last state's reason and the pending queries' errors

    def on_signal(signum, _frame) -> None:
        # Only a list append: a lock taken here (threading.Event.set) can deadlock with the main thread holding it
        # inside Event.wait when the signal lands, and the service then never shuts down.
        received.append(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        service.start()
        if scene is not None:
            from controller.experiments.scenes import arrange_world

            arrange_world(driver.world, scene, spot)
            log.info("wmra serve: scene %s, the bottle at world (%.2f, %.2f)", scene.name, *spot)
    except BaseException:
        service.close()  # whatever did start (the driver, the loop) is stopped and released
        raise
    try:
        while not received:
            time.sleep(SIGNAL_POLL_S)   # the handler runs during the sleep; the loop sees it within SIGNAL_POLL_S
    finally:
        reason = received[0] if received else "exiting"
        log.info("wmra serve: %s, shutting down (the arm is stopped first)", reason)
        service.close(reason)
    # Everything the service owned is closed and released by now (the arm stopped, its last state out, zenoh, the
    # planner, telemetry and the simulator told to end). The interpreter's own finalization after that (a collection
    # of the whole heap, joining the children multiprocessing and concurrent.futures know of) took up to 2.9 s beside
    # busy cores, past the 3 s a stop may take: the process ends here instead.
    gc.freeze()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(0)
