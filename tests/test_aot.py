"""The ahead-of-time kernel extension (robots.aot): built from these sources, the same
results as numba's JIT bit for bit, layouts dispatched or refused, dtypes checked, and a
stale build replaced by the JIT with a warning."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robots import aot

ROOT = Path(__file__).resolve().parents[1]

# Closed loops over every kernel of the tick: DLS, qp and hqp on the iiwa in Full mode, qp on
# the UR5 in Reduced mode, the safety filter on; then the numbers each one's trajectory gives.
_RUNS = [
    ("paper-test4", "dls"),
    ("paper-test4", "qp"),
    ("paper-test4", "hqp"),
    ("paper-test2", "qp"),
]
_SCRIPT = """
import json, sys
import numpy as np
from controller.sim.run import run_scenario
from controller.sim.scenario import load_scenario
from robots import aot
out = {}
for name, law in json.loads(sys.argv[2]):
    r = run_scenario(load_scenario(name), law=law)
    for field in ("q_rad", "dq_rad_s", "min_dist_m", "filter_correction"):
        out[f"{name}/{law}/{field}"] = np.asarray(getattr(r, field))
np.savez(sys.argv[1], **out)
print(json.dumps({"status": aot.status(), "numba": "numba" in sys.modules,
                  "llvmlite": "llvmlite" in sys.modules}))
"""


def _run(tmp_path: Path, kernels: str) -> tuple[dict, dict[str, np.ndarray]]:
    env = dict(os.environ, VEER_KERNELS=kernels)
    path = tmp_path / f"{kernels}.npz"
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(path), json.dumps(_RUNS)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    with np.load(path) as data:
        return info, {key: data[key] for key in data.files}


def test_the_extension_is_built_from_these_sources_for_this_cpu() -> None:
    assert aot.status() == "aot", f"the ahead-of-time kernels are {aot.status()}"
    manifest = json.loads(aot.MANIFEST.read_text())
    if manifest["cpu"]:  # compiled for a level of x86-64 this CPU has, not the generic one
        assert manifest["cpu"].startswith("x86-64-v") and aot._cpu_has(manifest["cpu"])
    assert set(manifest["kernels"]) == set(aot.KERNEL_MODULES)
    assert manifest["hash"] == aot.source_hash()


def test_closed_loops_are_the_same_bit_for_bit_without_numba(tmp_path: Path) -> None:
    info_aot, runs_aot = _run(tmp_path, "aot")
    info_jit, runs_jit = _run(tmp_path, "jit")
    # The ahead-of-time process ran every tick without importing numba or LLVM at all ...
    assert info_aot == {"status": "aot", "numba": False, "llvmlite": False}
    assert info_jit["status"] == "VEER_KERNELS=jit" and info_jit["numba"]
    # ... and its trajectories are the JIT's exactly: not one bit differs.
    assert set(runs_aot) == set(runs_jit) and len(runs_aot) == 4 * len(_RUNS)
    differ = [key for key in runs_aot if not np.array_equal(runs_aot[key], runs_jit[key])]
    assert differ == []
    assert all(runs_aot[f"{n}/{law}/q_rad"].shape[0] > 100 for n, law in _RUNS)


def _dense_inputs(rng: np.random.Generator) -> tuple:
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    po = rng.normal(size=(4, 3))
    return a, b, np.full(5, 0.05), po, np.full(4, 0.1)


def test_a_strided_input_runs_the_general_variant_with_the_same_result() -> None:
    from tasks import kernels

    kn = kernels.kernels()
    a, b, radius, po, pr = _dense_inputs(np.random.default_rng(5))
    results = []
    for strided in (False, True):
        ins = [a, b, radius, po, pr]
        if strided:  # every input a strided view (non-contiguous)
            ins = [np.repeat(x, 2, axis=0)[::2] for x in ins]
            assert not any(x.flags.c_contiguous for x in ins)
        outs = (np.zeros((5, 3)), np.zeros((5, 4)), np.zeros((5, 4)))
        dense = (np.zeros((3, 5, 4)), np.zeros((3, 5, 4)))
        kn.dense_distances(*ins, False, *outs, *dense)
        results.append((*outs, *dense))
    for got, want in zip(results[1], results[0], strict=True):
        assert np.array_equal(got, want)
    assert np.isfinite(results[0][1]).all() and (results[0][1] != 0.0).any()


def test_a_kernel_refuses_a_layout_it_has_no_variant_for() -> None:
    from controller.planning import kernels

    kn = kernels.kernels()
    knots = np.array([0.0, 0.5, 1.0])
    coef = np.zeros((1, 4, 3))
    x, w = np.polynomial.legendre.leggauss(8)
    strided = np.repeat(knots, 2)[::2]
    with pytest.raises(TypeError, match=r"planning\.kernels\.path_sample takes argument 0 C"):
        kn.path_sample(strided, coef, coef.copy(), x, w, 2, 0.25, 1.0, 1e-12, np.zeros(7))


def test_the_checks_name_an_argument_of_the_wrong_dtype() -> None:
    from controller.planning import kernels

    assert os.environ.get("VEER_KERNEL_CHECKS") == "1"  # set by conftest
    kn = kernels.kernels()
    coef = np.zeros((1, 4, 3))
    x, w = np.polynomial.legendre.leggauss(8)
    ints = np.array([0, 1, 2])  # int64: the same item size as the float64 it stands for
    with pytest.raises(TypeError, match="argument 0 must be a 1-d float64 array, got a 1-d int64"):
        kn.path_sample(ints, coef, coef.copy(), x, w, 2, 0.25, 1.0, 1e-12, np.zeros(7))
    with pytest.raises(TypeError, match="argument 5 must be int64, got float"):
        kn.path_sample(ints * 0.5, coef, coef.copy(), x, w, 2.0, 0.25, 1.0, 1e-12, np.zeros(7))


def test_a_stale_build_hands_over_to_the_jit_with_a_warning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    manifest = json.loads(aot.MANIFEST.read_text())
    manifest["hash"] = "0" * 64  # as if a kernel had been edited since the build
    stale = tmp_path / "_aot_kernels.json"
    stale.write_text(json.dumps(manifest))
    monkeypatch.setattr(aot, "MANIFEST", stale)
    monkeypatch.setattr(aot, "_state", {})
    assert aot.status() == "built from other sources (run `make kernels`)"
    with pytest.warns(RuntimeWarning, match="numba compiles them instead"):
        assert aot.load("tasks.kernels") is None
    manifest["hash"] = aot.source_hash()
    manifest["cpu"] = "x86-64-v9"  # a level no CPU has: built on another machine, say
    stale.write_text(json.dumps(manifest))
    monkeypatch.setattr(aot, "_state", {})
    assert aot.status() == "built for x86-64-v9, which this CPU is not (run `make kernels`)"
    monkeypatch.setattr(aot, "MANIFEST", tmp_path / "missing.json")
    monkeypatch.setattr(aot, "_state", {})
    assert aot.status() == "not built (run `make kernels`)"
    monkeypatch.setenv("VEER_KERNELS", "jit")
    monkeypatch.setattr(aot, "_state", {})
    assert aot.status() == "VEER_KERNELS=jit"
