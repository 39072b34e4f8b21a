"""Compile every numba kernel of the tick into numba's on-disk cache, once per machine.

Each kernel is compiled when it is first needed (a robot model built, a law built) and
cached next to its module; on a fresh machine that first time takes a minute or two in all.
``python -m controller.warmup`` pays it up front, as ``make run`` and ``make test`` do, so
that the first service start does not (a test or an operator waiting on it might give up).
"""

from __future__ import annotations

import time

__all__ = ["main", "warm_everything"]


def warm_everything() -> None:
    """Build each shipped robot, every law but the mink peer, the tick with its safety
    filter, and a path reference: everything that compiles a kernel."""
    import controller.planning.reference  # noqa: F401 - registers its kernel's warm-up
    from controller.laws import warm_laws
    from controller.params import ControlParams
    from controller.tick import Controller, ControllerConfig
    from robots import load_robot
    from robots.loader import available_robots

    params = ControlParams()
    for name in available_robots():
        robot = load_robot(name)
        warm_laws(robot, params)
        Controller(robot, ControllerConfig(), dt_s=0.002)


def main() -> None:
    start = time.perf_counter()
    warm_everything()
    elapsed = time.perf_counter() - start
    print(f"veer: kernels compiled or loaded from numba's cache in {elapsed:.1f} s")


if __name__ == "__main__":
    main()
