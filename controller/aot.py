"""Build the ahead-of-time kernel extension (``robots.aot``): ``python -m controller.aot``.

1. With ``VEER_KERNELS=jit``, warm every kernel as a service start does
   (``controller.warmup.warm_everything``): each numba dispatcher then holds exactly the
   signatures the tick and its warm-ups use.
2. For each kernel, write an entry that dispatches on its arrays' layouts at run time: for
   each of those signatures (most constrained first) a test that its C- or Fortran-ordered
   arguments are contiguous, then a call of the kernel with those arguments retyped to that
   layout (a view, no copy); last the general (strided) signature when the kernel has one,
   else a ``TypeError`` naming the arguments and the layouts it takes.
3. Compile every entry with ``numba.pycc`` into ``robots/_aot_kernels`` and write the
   manifest: the sources' hash and each kernel's argument types.

The kernels themselves are compiled with the JIT's options (numpy's error model: a division
by zero gives inf or NaN, as the numpy references do); only their entries use pycc's.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

__all__ = ["build", "main"]


def _layout_tests(numba: Any) -> dict[str, Any]:
    """Compiled helpers of the entries: contiguity tests and zero-copy retyping."""
    from numba.core import types
    from numba.core.imputils import impl_ret_borrowed
    from numba.extending import intrinsic

    def retype(layout: str):
        @intrinsic
        def as_layout(typingctx, arr):
            ret = types.Array(arr.dtype, arr.ndim, layout)

            def codegen(context, builder, sig, args):
                # Every layout has the same data model: only the static type changes.
                return impl_ret_borrowed(context, builder, sig.return_type, args[0])

            return ret(arr), codegen

        return as_layout

    # numpy's rule: an empty array is contiguous whatever its strides; so is a unit axis.
    @numba.njit
    def contiguous(a, fortran):
        if a.size == 0:
            return True
        expect = a.itemsize
        for j in range(a.ndim):
            i = j if fortran else a.ndim - 1 - j
            if a.shape[i] != 1 and a.strides[i] != expect:
                return False
            expect *= a.shape[i]
        return True

    return {"_as_C": retype("C"), "_as_F": retype("F"), "_contiguous": contiguous}


def _entry_source(qualname: str, signatures: list, types: Any) -> tuple[str, list]:
    """Python source of one kernel's entry and its exported (all-strided) argument types."""
    n = len(signatures[0].args)
    names = [f"a{i}" for i in range(n)]
    variants, general = [], False
    for sig in signatures:
        fixed = {
            i: t.layout
            for i, t in enumerate(sig.args)
            if isinstance(t, types.Array) and t.layout != "A"
        }
        if not fixed:
            general = True
        elif fixed not in variants:
            variants.append(fixed)
    variants.sort(key=len, reverse=True)
    lines = [f"def entry({', '.join(names)}):"]
    for fixed in variants:
        test = " and ".join(f"_contiguous({names[i]}, {lay == 'F'})" for i, lay in fixed.items())
        call = ", ".join(f"_as_{fixed[i]}({a})" if i in fixed else a for i, a in enumerate(names))
        lines += [f"    if {test}:", f"        return impl({call})"]
    if general:
        lines.append(f"    return impl({', '.join(names)})")
    else:
        want = "; or ".join(
            ", ".join(
                f"argument {i} {'C' if lay == 'C' else 'Fortran'}-contiguous"
                for i, lay in v.items()
            )
            for v in variants
        )
        lines.append(f"    raise TypeError('{qualname} takes {want}')")
    exported = [
        types.Array(t.dtype, t.ndim, "A") if isinstance(t, types.Array) else t
        for t in signatures[0].args
    ]
    return "\n".join(lines) + "\n", exported


def _general_signature(signature: Any, fixed: tuple[int, ...], types: Any) -> Any:
    """``signature`` with every array strided but those at ``fixed`` (a kernel's own
    workspaces, which its body reshapes): the variant a kernel listed in its module's
    ``AOT_GENERAL`` gets for layouts its warm-up did not foresee (under the JIT it would
    compile one more specialisation when they first came)."""
    args = [
        types.Array(t.dtype, t.ndim, "A") if isinstance(t, types.Array) and i not in fixed else t
        for i, t in enumerate(signature.args)
    ]
    return signature.return_type(*args)


def _cpu_level() -> str:
    """The highest x86-64 microarchitecture level (``robots.aot.CPU_LEVELS``) this CPU has,
    by LLVM's reading of it: the kernels are compiled for it, as the JIT compiles for the
    host (pycc's default, a generic x86-64, has no AVX: the point-cloud loops would not
    vectorise). A level, not the host's model name: a virtual machine may hide some of its
    model's features."""
    import platform

    from llvmlite import binding

    from robots import aot

    if platform.machine() not in ("x86_64", "AMD64"):
        return ""
    have = {name for name, on in binding.get_host_cpu_features().items() if on}
    for level, needs in aot.CPU_LEVELS:
        if {llvm for llvm, _ in needs} <= have:
            return level
    return ""


def _spec(t: Any, types: Any) -> Any:
    """A manifest entry of one argument type: ``[dtype, ndim]`` or a scalar's name."""
    if isinstance(t, types.Array):
        return [str(t.dtype), t.ndim]
    if isinstance(t, types.Boolean):
        return "bool"
    return str(t)


def build(force: bool = False, verbose: bool = False) -> float | None:
    """Compile the extension and write its manifest; returns the seconds it took, or None
    when the one in place was built from these sources already (unless ``force``)."""
    from robots import aot

    if not force and aot.status() == "aot":
        return None
    os.environ["VEER_KERNELS"] = "jit"
    aot._state.clear()  # status() asked before the variable was set
    start = time.perf_counter()
    import numba
    from numba.core import types
    from numba.pycc import CC

    from controller.warmup import warm_everything

    source_hash = aot.source_hash()  # of the sources the warm-up below compiles
    warm_everything()
    helpers = _layout_tests(numba)
    name = aot.EXTENSION.rsplit(".", 1)[1]
    cc = CC(name)
    # Built aside and moved into place: a running process may have the old one mapped.
    stage = Path(tempfile.mkdtemp(prefix=".aot-", dir=aot.MANIFEST.parent))
    cc.output_dir = str(stage)
    cc.verbose = verbose
    cc.target_cpu = _cpu_level()
    manifest: dict[str, Any] = {"hash": source_hash, "cpu": cc.target_cpu, "kernels": {}}
    for module in aot.KERNEL_MODULES:
        source_module = importlib.import_module(module)
        jitted = vars(source_module.jit_kernels())
        general = getattr(source_module, "AOT_GENERAL", {})
        specs = manifest["kernels"][module] = {}
        for kernel, fn in jitted.items():
            sigs = list(fn.nopython_signatures)
            ret = {s.return_type for s in sigs}
            if len(ret) != 1:
                raise RuntimeError(f"{module}.{kernel}: return types differ: {ret}")
            if kernel in general:
                sigs.append(_general_signature(sigs[0], general[kernel], types))
            impl = numba.njit(error_model="numpy")(fn.py_func)
            source, exported = _entry_source(f"{module}.{kernel}", sigs, types)
            space = dict(helpers)
            space["impl"] = impl
            exec(compile(source, f"<entry {module}.{kernel}>", "exec"), space)
            cc.export(aot.export_name(module, kernel), ret.pop()(*exported))(space["entry"])
            specs[kernel] = {"args": [_spec(t, types) for t in exported]}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", numba.NumbaPendingDeprecationWarning)
            cc.compile()
        (built,) = stage.iterdir()
        os.replace(built, aot.MANIFEST.parent / built.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    tmp = aot.MANIFEST.with_suffix(".tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, aot.MANIFEST)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="rebuild even when up to date")
    seconds = build(force=parser.parse_args().force)
    if seconds is None:
        print("veer: the ahead-of-time kernels are up to date")
    else:
        print(f"veer: kernels compiled ahead of time in {seconds:.1f} s")


if __name__ == "__main__":
    main()
