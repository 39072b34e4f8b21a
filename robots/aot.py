"""The tick's kernels compiled ahead of time: one extension module, loaded without numba.

``python -m controller.aot`` (``make kernels``) compiles every numba kernel of the tick
(``KERNEL_MODULES``) with numba's ahead-of-time compiler into ``robots/_aot_kernels``, a
plain CPython extension, and writes beside it a manifest (``_aot_kernels.json``): the hash of
the kernels' sources it was built from and each kernel's argument types. A process that loads
it never imports numba or llvmlite: together they hold ~120 MB of a controller's resident
memory (LLVM's library, and the IR numba keeps of every function it compiled), which is what
kept the service above its 300 MB budget (docs/architecture.md §2, the compiled hot path).

Each exported kernel is the numba kernel itself, compiled for the layouts it was compiled for
at its JIT warm-up: a compiled entry checks at run time which of those layouts its arrays
have and calls that variant (the general, strided one when no faster one fits), or raises
``TypeError`` when none does. What the extension's argument conversion does not check is
an array's dtype (only its item size) and writability: the kernels' callers pass their own
float64/int64 buffers, and with ``VEER_KERNEL_CHECKS=1`` (the test suite sets it) every call
is checked against the manifest in Python first, so a wrong dtype fails a test instead of
being reinterpreted.

``VEER_KERNELS=jit`` skips the extension. When it is missing or was built from other sources
(a kernel edited since ``make kernels``), the kernels are compiled by numba's JIT as before,
with a warning that names the reason.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = [
    "EXTENSION",
    "KERNEL_MODULES",
    "MANIFEST",
    "export_name",
    "kernels_of",
    "load",
    "source_hash",
    "status",
]

#: The modules whose ``kernels()`` the extension serves, in build order.
KERNEL_MODULES = (
    "robots.kernels",
    "tasks.kernels",
    "controller.laws.dls_kernels",
    "controller.laws.qp_kernels",
    "controller.planning.kernels",
    "controller.filter_kernels",
)
_ROOT = Path(__file__).resolve().parent.parent
#: The extension's import name, and its manifest.
EXTENSION = "robots._aot_kernels"
MANIFEST = Path(__file__).resolve().parent / "_aot_kernels.json"
#: Files whose change makes the extension stale (the kernels, this loader, its builder).
_SOURCES = (
    *(m.replace(".", "/") + ".py" for m in KERNEL_MODULES),
    "robots/aot.py",
    "controller/aot.py",
)

#: x86-64 microarchitecture levels, best first: each one's features as LLVM and Linux's
#: /proc/cpuinfo name them (the build picks the level, a loading process checks it).
_V2 = (("cx16", "cx16"), ("sahf", "lahf_lm"), ("popcnt", "popcnt"), ("sse3", "pni"),
       ("sse4.1", "sse4_1"), ("sse4.2", "sse4_2"), ("ssse3", "ssse3"))  # fmt: skip
_V3 = (*_V2, ("avx", "avx"), ("avx2", "avx2"), ("bmi", "bmi1"), ("bmi2", "bmi2"),
       ("f16c", "f16c"), ("fma", "fma"), ("lzcnt", "abm"), ("movbe", "movbe"),
       ("xsave", "xsave"))  # fmt: skip
_V4 = (*_V3, ("avx512f", "avx512f"), ("avx512bw", "avx512bw"), ("avx512cd", "avx512cd"),
       ("avx512dq", "avx512dq"), ("avx512vl", "avx512vl"))  # fmt: skip
CPU_LEVELS = (("x86-64-v4", _V4), ("x86-64-v3", _V3), ("x86-64-v2", _V2))

_state: dict[str, Any] = {}
#: The kernels served to each module (kernels_of).
_served: dict[str, SimpleNamespace] = {}


def _cpu_has(level: str) -> bool:
    """Whether this CPU has every feature of ``level`` ("" = the generic target: yes)."""
    if not level:
        return True
    needs = dict(CPU_LEVELS).get(level)
    if needs is None:
        return False
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines()
                  if line.startswith("flags")), [])  # fmt: skip
    return {linux for _, linux in needs} <= set(flags)


def source_hash() -> str:
    """SHA-256 over the kernels' sources, the numba release and the Python ABI."""
    from importlib.metadata import version

    digest = hashlib.sha256()
    for rel in _SOURCES:
        digest.update(rel.encode())
        digest.update((_ROOT / rel).read_bytes())
    digest.update(version("numba").encode())
    digest.update(sys.implementation.cache_tag.encode())
    return digest.hexdigest()


def export_name(module: str, kernel: str) -> str:
    """The extension's symbol of ``module``'s kernel ``kernel``."""
    return module.replace(".", "_") + "__" + kernel


def status() -> str:
    """``"aot"`` when the extension serves the kernels, else why not (one line)."""
    if "status" not in _state:
        _state["status"], _state["ext"], _state["manifest"] = _open()
    return _state["status"]


def _open() -> tuple[str, Any, dict | None]:
    if os.environ.get("VEER_KERNELS", "").strip().lower() == "jit":
        return "VEER_KERNELS=jit", None, None
    try:
        manifest = json.loads(MANIFEST.read_text())
    except FileNotFoundError:
        return "not built (run `make kernels`)", None, None
    if manifest.get("hash") != source_hash():
        return "built from other sources (run `make kernels`)", None, None
    if not _cpu_has(manifest.get("cpu", "")):
        return (
            f"built for {manifest.get('cpu')}, which this CPU is not (run `make kernels`)",
            None,
            None,
        )
    try:
        ext = importlib.import_module(EXTENSION)
    except ImportError as exc:
        return f"not importable ({exc})", None, None
    return "aot", ext, manifest


def kernels_of(module: str, jit: Callable[[], SimpleNamespace]) -> SimpleNamespace:
    """``module``'s kernels, the same namespace for the whole process: from the extension
    (:func:`load`), else ``jit()`` (the module's own numba compilation)."""
    served = _served.get(module)
    if served is None:
        served = _served[module] = load(module) or jit()
    return served


def load(module: str) -> SimpleNamespace | None:
    """``module``'s kernels from the extension, or None (with a warning, once per process,
    unless ``VEER_KERNELS=jit`` asked for it) when the JIT must compile them."""
    why = status()
    if why != "aot":
        if not why.startswith("VEER_KERNELS") and not _state.get("warned"):
            _state["warned"] = True
            warnings.warn(
                f"veer: the ahead-of-time kernels are {why}; numba compiles them instead",
                RuntimeWarning,
                stacklevel=3,
            )
        return None
    ext, kernels = _state["ext"], _state["manifest"]["kernels"][module]
    check = os.environ.get("VEER_KERNEL_CHECKS", "") == "1"
    fns = {}
    for name, spec in kernels.items():
        fn = getattr(ext, export_name(module, name))
        fns[name] = _checked(f"{module}.{name}", fn, spec["args"]) if check else fn
    return SimpleNamespace(**fns)


_SCALARS: dict[str, tuple[type, ...]] = {
    "float64": (float, int, np.floating, np.integer),
    "int64": (int, np.integer),
    "bool": (bool, np.bool_),
}


def _checked(qualname: str, fn: Callable, args: list) -> Callable:
    """``fn`` behind a check of every argument against the manifest's types (tests only)."""

    def call(*values: Any) -> Any:
        if len(values) != len(args):
            raise TypeError(f"{qualname} takes {len(args)} arguments, got {len(values)}")
        for i, (value, spec) in enumerate(zip(values, args, strict=True)):
            if isinstance(spec, list):  # [dtype, ndim]
                ok = (
                    isinstance(value, np.ndarray)
                    and value.dtype == np.dtype(spec[0])
                    and value.ndim == spec[1]
                )
                want = f"a {spec[1]}-d {spec[0]} array"
            else:
                ok = isinstance(value, _SCALARS[spec]) and (
                    spec == "bool" or not isinstance(value, bool | np.bool_)
                )
                want = spec
            if not ok:
                got = (
                    f"a {value.ndim}-d {value.dtype} array"
                    if isinstance(value, np.ndarray)
                    else type(value).__name__
                )
                raise TypeError(f"{qualname}: argument {i} must be {want}, got {got}")
        return fn(*values)

    return call
