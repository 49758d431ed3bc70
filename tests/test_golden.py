"""Bit-identity of decompose: trees of small seeded synth captures against hashes recorded
from the code before the issue-11 refactor (a7413d5).  A change that alters any byte of
a tree (weights, maps, curves, tree.json less its machine-dependent provenance) fails here;
a deliberate change of the method must re-record the hash and say why in its commit.

Hashes: tools/tree_hash.py.  The demo capture (virtual gantry, 64x64, 200 shots) gave
836b7d1e... before the refactor; see the issue-11 note for after.

Re-recorded for issue 12: decompose now ends with the Principled fit, so a tree holds
pbr/ (params.json and its maps, part of the hash) and tree.json's options the new
`pbr: true`. Every other file is unchanged: with --no-pbr, and the `pbr` key taken out
of tree.json's options, each case still gives its pre-issue-12 hash
(plain 5c2a6822..., normals 318068b1..., auto2d 4d64a0fa...).

Re-recorded for issue 15: terms auto scores K by bi-cross-validation (scores.choose_terms),
so auto2d's tree.json holds other terms_scores; its K (3) and every other file are unchanged.

Re-recorded for issues 15 and 16, two deliberate changes: the default mu is 100 (was 10;
alone it gave plain 42b0707c..., and with `--mu 10` the previous hashes); and Tree 3 fits
the Ward lobe on a subset of each texel's observations, polished on all of them, with no
refinement iterations by default (tree.json's options of every case hold the new
normal_iterations 0; the normals case passes --normal-iterations 1 and so still refines once).

Re-recorded for issue 16 (normals only): the Ward fit's frame transform is a batched matmul
(was einsum) and its Jacobian is parameter-major, which moves the fixture's Ward normals
by at most 0.045 degrees (median 3e-5; their error against the truth is unchanged, 4.483
degrees mean); the tree factored in those frames then has a 1% different frame error
(0.7737 against 0.7652), so the one refinement iteration this case asks for is kept
where it was rejected before (00bcc251...). Then the in-process Ward fit runs its blocks
with one BLAS thread (the threads of alternate.texel_frames; Dask and pool workers do too),
which moves the fixture's Ward normals by rounding only (73a940ba...).

Re-recorded for issue 12: the texel maps of pbr/ come from the lattice of the weight
simplex (pbr/lattice.py) instead of the blend of the bases' parameters; pbr/params.json
says so (texel_method "lattice", lattice_steps 3). Only pbr/ changed: the plain case's
tree with the previous code differs in pbr/*.exr and those two keys of params.json alone
(plain 26a3b5b7..., normals 6c1ff8b6..., auto2d 5eb99fda...).

Re-recorded for issue 15 (plain and normals, the 1D trees): the 1D level splits each g_d
into s_0(theta_d) + s_1(theta_d) r(phi_d), free or faded (levels.curves_d), so those trees
hold one more term per kind (and tree.json other 1D errors). auto2d, a 2D tree, is unchanged.

Re-recorded with the machine's SIMD kernels pinned (KERNELS below): OpenBLAS and numpy pick
their kernels by CPU, and those round differently. The hashes above came from an AVX-512
Intel machine (OpenBLAS SkylakeX kernels; OPENBLAS_CORETYPE=SkylakeX reproduces plain
c9547f67... on an AMD EPYC, whose own Haswell kernels give e51581b6...). The decompositions
here run on OpenBLAS's Haswell kernels and numpy's AVX2 loops, which every x86-64 machine
with AVX2 and FMA has, so the hashes should not depend on which such machine runs them
(checked on one machine only: unpinned there, plain gives e51581b6...; pinned, 5ebacf8c...).

Re-recorded for issue 15 (all cases, pinned kernels): the 2D maps' and 1D curves' weakly
determined entries are push-pulled from their neighbours (levels.fill_weak), which moves
g_d cells and theta_d rows with little weight (plain 5ebacf8c..., normals 3bbcd074...,
auto2d ba257ebd... before).

Re-recorded for issue 15 (plain and normals, the 1D trees): f_1 and the theta_d curves
of each basis are refitted together on its table (backfit.py), so the 1D leaves move
(plain 9298f6c6..., normals 7919b4e5... before). auto2d, a 2D tree, is unchanged.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
from tree_hash import tree_hash  # noqa: E402

# The same kernels on every x86-64 machine with AVX2 and FMA (see above).
KERNELS = {"OPENBLAS_CORETYPE": "Haswell",
           "NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX "
                                       "AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"}

CASES = {
    # name: (synth flags, decompose flags, sha256 of the tree)
    "plain": ([], ["--terms", "3"],
              "ae580e9a7a76f2264133ab70ba32174bf50a87a692b048ad1b760a3550919d94"),
    "normals": (["--normals"], ["--terms", "3", "--normals", "on", "--normal-iterations", "1"],
                "4d9464b0adc89f061685ab8a9601e9374d9efeee0adf2f45db5ea8233e79b5c5"),
    "auto2d": ([], ["--levels", "2d", "--max-terms", "3"],
               "29667e2823b539ea3d99ee0a3b040f3af7a212125728ba11d83c57080f6103ab"),
}


def _run(*args):
    proc = subprocess.run([sys.executable, "-m", "ist_addon", *args], cwd=ROOT,
                          capture_output=True, text=True, env={**os.environ, **KERNELS})
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.parametrize("name", sorted(CASES))
def test_decompose_is_bit_identical_to_the_recorded_tree(tmp_path, name):
    synth, flags, expected = CASES[name]
    cap = tmp_path / "cap"
    _run("synth", "--preset", "demo", "--size", "16", "--images", "40", *synth,
         "--out", str(cap), "--quiet")
    out = tmp_path / "t.ist"
    _run("decompose", str(cap), "-o", str(out), "--progress", "none", *flags)
    got = tree_hash(out)
    print(f"\n[golden] {name}: {got}")
    assert got == expected
