"""The seeds of a study's runs and of the references lterror renders.

Run ``idx`` of the ``p``-th (scene, algorithm) pair (study order: scenes outer, algorithms inner)
gets ``derive_seed(study_seed, p, idx)``: the 31-bit key ``p * 2**20 + idx`` through a 4-round
Feistel permutation of 32-bit integers whose round keys are BLAKE2b hashes of the study seed,
cycle-walked into ``[0, 2**31)``. A permutation is injective, so no two runs of a study share a
seed (not merely "unlikely to"); a run's seed does not depend on N, so a study extended with a
larger ``runs`` keeps its seeds; and every seed fits a signed 32-bit integer, which every
renderer's ``--seed`` accepts. Limits: 2**20 runs per pair, 2**11 pairs. A budget ladder's rung
``m`` (``budgets = [...]``) is a pair of its own (its own folder ``runs/<scene>/<algorithm>@<m>x``,
:func:`lterror.naming.algorithm_stem`) whose run ``idx`` takes the key ``(m - 1) * 2**15 + idx``
of its algorithm's block (:func:`run_seed`): rung 1 is the algorithm's own runs, and a rung added
on resume is the only one rendered.
"""

from __future__ import annotations

import functools
import hashlib

from lterror.study import MAX_LADDER_RUNS, MAX_MULTIPLE, MAX_PAIRS, MAX_RUNS

__all__ = ["derive_seed", "reference_seed", "run_filename", "run_seed"]

_RUN_BITS = 20
_SEED_BITS = 31


@functools.lru_cache(maxsize=64)
def _round_keys(study_seed: int) -> tuple[int, ...]:
    return tuple(int.from_bytes(hashlib.blake2b(f"lterror-seed/{study_seed}/{r}".encode(), digest_size=4).digest(),
                           "little") for r in range(4))


def _feistel32(x: int, keys: tuple[int, ...]) -> int:
    left, right = x >> 16, x & 0xFFFF
    for k in keys:
        f = ((right * 0x9E3779B1) ^ k) & 0xFFFFFFFF
        f = ((f ^ (f >> 15)) * 0x85EBCA6B) & 0xFFFFFFFF
        left, right = right, left ^ ((f >> 16) & 0xFFFF)
    return (left << 16) | right


def derive_seed(study_seed: int, pair: int, idx: int) -> int:
    """The seed of run ``idx`` of the ``pair``-th (scene, algorithm); see the module docstring."""
    if not 0 <= idx < MAX_RUNS or not 0 <= pair < MAX_PAIRS:
        raise ValueError(f"run {idx} of pair {pair} is outside the seed layout ({MAX_RUNS} runs, {MAX_PAIRS} pairs)")
    keys = _round_keys(study_seed)
    x = (pair << _RUN_BITS) | idx
    while True:  # cycle-walking: a permutation of [0, 2**32) restricted to [0, 2**31) stays one
        x = _feistel32(x, keys)
        if x < (1 << _SEED_BITS):
            return x


def run_seed(study_seed: int, pair: int, idx: int, *, multiple: int = 1) -> int:
    """The seed of run ``idx`` of rung ``multiple`` of the ``pair``-th (scene, algorithm)'s budget
    ladder: the key ``(multiple - 1) * 2**15 + idx`` of the pair's seed block. Rung 1 is the
    algorithm's own runs (``derive_seed(study_seed, pair, idx)``); the study allows at most 2**15
    runs and multiples up to 32 with a ladder (lterror.study), so no two runs share a key, and a
    rung added later keeps every other rung's seeds. A progressive renderer's rung is therefore
    a fresh run with its own seed, not a continuation of a shorter one."""
    if multiple != 1 and not (1 <= multiple <= MAX_MULTIPLE and 0 <= idx < MAX_LADDER_RUNS):
        raise ValueError(f"run {idx} of rung {multiple} is outside the ladders' seed layout")
    return derive_seed(study_seed, pair, (multiple - 1) * MAX_LADDER_RUNS + idx)


def run_filename(idx: int, seed: int) -> str:
    return f"{idx:05d}_seed{seed}.exr"


def reference_seed(study_seed: int, n_pairs: int, scene_index: int, idx: int) -> int:
    """The seed of run ``idx`` of the rendered reference of the ``scene_index``-th scene: the
    seed layout's block ``n_pairs + scene_index``, after every pair's, so it is no run's seed."""
    return derive_seed(study_seed, n_pairs + scene_index, idx)
