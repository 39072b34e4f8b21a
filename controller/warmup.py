"""Load or compile every kernel of the tick, once: ``python -m controller.warmup``.

:func:`warm_everything` builds each shipped robot, every law but the mink peer and the tick,
which loads every kernel. With the ahead-of-time extension (``robots.aot``, built by ``make
kernels``) that takes about a second; without it numba compiles each kernel into its on-disk
cache, a minute or two on a fresh machine. ``python -m controller.aot`` runs it under the JIT
to learn each kernel's layouts before compiling them ahead of time.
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


def _aot_status() -> str:
    from robots import aot

    why = aot.status()
    return "ahead of time" if why == "aot" else f"numba's JIT: the ahead-of-time kernels are {why}"


def main() -> None:
    start = time.perf_counter()
    warm_everything()
    elapsed = time.perf_counter() - start
    print(f"veer: kernels ready in {elapsed:.1f} s ({_aot_status()})")


if __name__ == "__main__":
    main()
