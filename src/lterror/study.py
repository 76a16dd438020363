"""Study files: what to render, how often and with which budget.

A study is a TOML file (the contract; it may grow but not change)::

    name = "caustics"
    seed = 1                     # study seed: every run's seed is derived from it
    runs = 64                    # N per (scene, algorithm), at least 2
    resolution = [128, 128]      # optional override of the scenes' own: [width, height]
    threads = 1                  # optional: threads per run (default 1; workers fill the cores)
    retries = 2                  # optional: extra attempts of a failed run, with the same seed

    [[scene]]
    name = "caustic"             # a built-in scene; other keys are its parameters ...
    # builtin = "box"            # ... (the built-in's name when `name` is a different label)
    # file = "scenes/x.xml"      # ... or a renderer's own scene file (relative to the study file)
    # reference = "ref.exr"      # optional reference image, or one lterror renders itself:
    # reference = { algorithm = "pt", spp = 1024, runs = 8 }   # the mean of 8 runs at 1024 spp

    [[algorithm]]
    name = "pt"                  # label used in outputs and reports
    renderer = "mitsuba"         # "mitsuba" | "command" | "luxcore"
    integrator = "path"
    sampler = "independent"
    max_depth = 8
    spp = 4                      # a fixed budget ...
    # target_seconds = 0.5       # ... or a time budget, calibrated to an spp
    # timeout = 60               # optional: seconds a render may take before it is stopped (failed)
    # threads = 2                # optional: this algorithm's threads per run (default: the study's
                                 # threads if set, else what the renderer prefers: cycles 2, others 1)
    # budgets = [1, 2, 4, 8]     # optional: a budget ladder, N runs at each multiple of the budget

A budget ladder (``budgets``, integer multiples from 1 to 32 that include 1) renders ``runs`` fresh
runs at every multiple of the algorithm's ``spp`` (or of its ``target_seconds``): rung 1 is the
algorithm itself, rung ``m`` an algorithm of its own labelled ``"<name> @<m>x"``
(:func:`lterror.naming.rung_label`), with its own seeds, run folder and descriptor; ``lterror
convergence`` fits the rate of its error over the ladder. The rungs may grow on resume (only a
new rung is rendered).

Names are labels; where they become paths they go through :func:`lterror.naming.slugify`, and two
labels with the same slug are refused. Every problem raises :class:`lterror.errors.StudyError`
naming the file, the key as ``table[index].key`` (0-based, e.g. ``algorithm[1].sampler``) and the
allowed values.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lterror.errors import LterrorError, StudyError
from lterror.naming import algorithm_stem, rung_label, rung_of, slugify

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["AlgorithmSpec", "ReferenceSpec", "SceneSpec", "Study", "load_study", "parse_study", "MAX_RUNS",
           "MAX_PAIRS", "MAX_THREADS", "MAX_WORKERS", "MAX_SIDE", "MAX_COUNT", "MAX_SECONDS",
           "MAX_REFERENCE_RUNS", "MAX_MULTIPLE", "MAX_LADDER_RUNS"]

#: limits of the seed layout (see :func:`lterror.runner.derive_seed`)
MAX_RUNS = 1 << 20
MAX_PAIRS = 1 << 11
# Limits checked when a study is read, so that an absurd value is one message before anything
# renders instead of a failure of every run (docs/generation.md, "Limits"):
#: threads per run, and worker processes
MAX_THREADS = 1024
MAX_WORKERS = 1024
#: each side of the image (16384 x 16384 is 2**28 pixels, 3 GiB as float RGB)
MAX_SIDE = 16384
#: spp, max_depth and every other integer of an [[algorithm]] table: renderers take 32-bit counts
MAX_COUNT = 2**31 - 1
#: target_seconds and timeout (about 11.6 days)
MAX_SECONDS = 1e6
#: the largest multiple of a budget ladder, and the runs per rung a study with a ladder may have:
#: rung m's run idx is the key (m - 1) * 2**15 + idx of its pair's seed block (lterror.runner)
MAX_MULTIPLE = 32
MAX_LADDER_RUNS = 1 << 15
#: runs of a reference lterror renders itself (``[[scene]] reference = { ..., runs = M }``)
MAX_REFERENCE_RUNS = 4096

TOP_KEYS = {"name", "seed", "runs", "resolution", "threads", "retries", "scene", "algorithm", "description"}
SCENE_KEYS = {"name", "builtin", "file", "reference"}
#: keys of a ``[[scene]] reference = { ... }`` table (a reference lterror renders)
REFERENCE_KEYS = {"algorithm", "spp", "runs", "timeout"}
#: keys every [[algorithm]] table may have; a backend adds its own (RenderBackend.option_keys)
ALGORITHM_KEYS = {"name", "renderer", "integrator", "sampler", "max_depth", "spp", "target_seconds",
                  "timeout", "threads", "description", "budgets"}


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference lterror renders itself: ``[[scene]] reference = { algorithm, spp, runs }``.

    The mean of ``runs`` independent runs of the study's algorithm ``algorithm`` (its renderer and
    settings) at ``spp`` samples per pixel, whose per-pixel noise variance is therefore known
    (see :mod:`lterror.runner`). ``timeout`` (seconds per reference run) replaces the algorithm's
    own when given.
    """

    algorithm: str
    spp: int
    runs: int
    timeout: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """What identifies the reference's runs (stored in the manifest, compared on resume)."""
        d: dict[str, Any] = {"algorithm": self.algorithm, "spp": self.spp, "runs": self.runs}
        if self.timeout is not None:
            d["timeout"] = self.timeout
        return d

    def describe(self, scene: str) -> str:
        return f"reference of {scene}: {self.runs} runs at {self.spp} spp ({self.algorithm})"


@dataclass(frozen=True)
class SceneSpec:
    """One ``[[scene]]`` table.

    ``builtin`` is the built-in scene's name (None for a ``file`` scene); ``params`` its
    parameters; ``file`` and ``reference`` are absolute paths (resolved against the study file).
    ``rendered_reference`` is set instead of ``reference`` when the table asks lterror to render
    the reference (``reference = { algorithm = ..., spp = ..., runs = ... }``).
    """

    name: str
    slug: str
    builtin: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    file: Path | None = None
    reference: Path | None = None
    rendered_reference: ReferenceSpec | None = None

    def load(self, *, resolution: tuple[int, int] | None = None):
        """The scene object a backend's ``prepare`` takes: a built-in Scene or the file's Path."""
        if self.file is not None:
            return self.file
        from lterror import scenes

        scene = scenes.builtin_scene(self.builtin, **self.params)
        if resolution is not None:
            scene = scene.with_resolution(*resolution)
        return scene

    def default_resolution(self) -> tuple[int, int] | None:
        """The built-in scene's own (width, height); None for a file scene."""
        if self.file is not None:
            return None
        return tuple(self.load().resolution)


@dataclass(frozen=True)
class AlgorithmSpec:
    """One ``[[algorithm]]`` table; ``options`` is the table as written without ``budgets`` (what a
    backend gets).

    ``threads`` is its threads per run: the table's ``threads``, else the study's, else the
    renderer's :attr:`~lterror.render.base.RenderBackend.preferred_threads`. ``budgets`` is its
    ladder (sorted multiples, ``(1,)`` without one). A rung of a ladder (:meth:`rung`) is an
    AlgorithmSpec too, with ``ladder`` (the algorithm's label) and ``multiple`` set and the budget
    multiplied.
    """

    name: str
    slug: str
    renderer: str
    options: dict[str, Any]
    spp: int | None = None
    target_seconds: float | None = None
    threads: int = 1
    budgets: tuple[int, ...] = (1,)
    ladder: str | None = None
    multiple: int = 1

    def rung(self, multiple: int) -> "AlgorithmSpec":
        """Rung ``multiple`` of this algorithm's ladder: itself for 1, else the algorithm labelled
        :func:`lterror.naming.rung_label` with ``multiple`` times its spp or target_seconds."""
        if multiple == 1:
            return self
        options = dict(self.options)
        spp = target = None
        if self.spp is not None:
            spp = options["spp"] = self.spp * multiple
        else:
            target = options["target_seconds"] = self.target_seconds * multiple
        name = rung_label(self.name, multiple)
        return AlgorithmSpec(name=name, slug=algorithm_stem(name), renderer=self.renderer, options=options,
                             spp=spp, target_seconds=target, threads=self.threads, budgets=(multiple,),
                             ladder=self.name, multiple=multiple)


@dataclass(frozen=True)
class Study:
    """A parsed, validated study.

    ``text`` is the file's content as read (stored in the manifest); ``path`` the file (None when
    parsed from a string).
    """

    name: str
    seed: int
    runs: int
    scenes: tuple[SceneSpec, ...]
    algorithms: tuple[AlgorithmSpec, ...]
    resolution: tuple[int, int] | None = None
    threads: int = 1
    retries: int = 2
    text: str = ""
    path: Path | None = None
    data: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def slug(self) -> str:
        return slugify(self.name)

    def max_threads(self) -> int:
        """The most threads any algorithm's runs use (what the default worker count is sized for)."""
        return max(a.threads for a in self.algorithms)

    def pairs(self) -> list[tuple[SceneSpec, AlgorithmSpec]]:
        """Every (scene, algorithm) in study order: scenes outer, algorithms inner."""
        return [(s, a) for s in self.scenes for a in self.algorithms]

    def rendered_pairs(self) -> list[tuple[int, SceneSpec, AlgorithmSpec]]:
        """Every (scene, algorithm) that gets runs, ladders' rungs included, as ``(position of its
        pair in pairs(), scene, algorithm or rung)``: each pair followed by its other rungs, ascending."""
        return [(pos, s, a.rung(m)) for pos, (s, a) in enumerate(self.pairs()) for m in a.budgets]

    def resolution_for(self, scene: SceneSpec) -> tuple[int, int] | None:
        """(width, height) the scene is rendered at: the study's override or the scene's own."""
        return self.resolution if self.resolution is not None else scene.default_resolution()

    def algorithm(self, name: str) -> AlgorithmSpec:
        """The ``[[algorithm]]`` labelled ``name``."""
        for a in self.algorithms:
            if a.name == name:
                return a
        raise KeyError(name)

    def references(self) -> dict[str, dict[str, Any]]:
        """The references lterror renders, by scene label: ``{scene: ReferenceSpec.as_dict()}``.

        Not part of :meth:`identity` (adding one to a study does not change its runs); the runner
        compares them with the ones its manifest holds instead (a changed one is refused, a larger
        ``runs`` extends it)."""
        return {s.name: s.rendered_reference.as_dict() for s in self.scenes if s.rendered_reference is not None}

    def identity(self) -> dict[str, Any]:
        """What must not change on resume: the parsed study without ``runs``, ``retries``, ladders'
        ``budgets`` and references (which do not affect the runs; a rendered reference's table is checked on its
        own, see :meth:`references`), plus a hash of every scene file's content."""
        data = json.loads(json.dumps(self.data, default=str))
        for key in ("runs", "retries", "description"):
            data.pop(key, None)
        for table in data.get("scene", []):
            table.pop("reference", None)
        for table in data.get("algorithm", []):  # rungs may be added (each has its own seeds)
            table.pop("budgets", None)
        data["scene_files"] = {s.name: _sha256(s.file) for s in self.scenes if s.file is not None}
        return data


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_study(path: str | Path) -> Study:
    """Read and validate a study file.

    Raises
    ------
    StudyError
        The file is missing, not TOML, or invalid; the message names the key and the remedy.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError(f"{p}: no such study file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{p}: cannot read the study file ({exc})") from None
    return parse_study(text, source=p)


def parse_study(text: str, *, source: str | Path | None = None) -> Study:
    """Parse and validate a study from TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : path-like, optional
        The file it came from: named in messages, and relative ``file``/``reference`` paths are
        resolved against its folder (else against the working directory).
    """
    where = str(source) if source is not None else "<study>"
    base = Path(source).resolve().parent if source is not None else Path.cwd()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{where}: not a valid TOML file: {exc}") from None
    v = _Validator(where)
    v.unknown(data, TOP_KEYS, "")

    name = v.string(data, "name", "", required=True)
    seed = v.integer(data, "seed", "", required=True, minimum=0, maximum=2**63 - 1)
    runs = v.integer(data, "runs", "", required=True, minimum=2, maximum=MAX_RUNS)
    threads = v.integer(data, "threads", "", default=1, minimum=1, maximum=MAX_THREADS)
    retries = v.integer(data, "retries", "", default=2, minimum=0, maximum=100)
    resolution = None
    if "resolution" in data:
        res = data["resolution"]
        if (not isinstance(res, list) or len(res) != 2
                or not all(isinstance(x, int) and not isinstance(x, bool) and 2 <= x <= MAX_SIDE for x in res)):
            raise StudyError(f"{where}: resolution = {res!r} must be [width, height] with two integers from 2 "
                             f"to {MAX_SIDE}")
        resolution = (int(res[0]), int(res[1]))

    scene_tables = v.tables(data, "scene")
    algo_tables = v.tables(data, "algorithm")
    scenes = tuple(_parse_scene(v, t, i, base) for i, t in enumerate(scene_tables))
    study_threads = threads if "threads" in data else None
    algorithms = tuple(_parse_algorithm(v, t, i, study_threads) for i, t in enumerate(algo_tables))
    v.unique_slugs("scene", [s.name for s in scenes])
    v.unique_slugs("algorithm", [a.name for a in algorithms])
    if runs > MAX_LADDER_RUNS and any(a.budgets != (1,) for a in algorithms):
        i = next(i for i, a in enumerate(algorithms) if a.budgets != (1,))
        raise StudyError(f"{where}: runs = {runs} with algorithm[{i}].budgets: a study with a budget ladder has "
                         f"at most {MAX_LADDER_RUNS} runs per rung (each rung has its own block of seeds); lower "
                         "runs or split the study")
    if len(scenes) * len(algorithms) > MAX_PAIRS:
        raise StudyError(f"{where}: {len(scenes)} scenes x {len(algorithms)} algorithms is more than "
                         f"{MAX_PAIRS} pairs; split the study")
    scenes = _resolve_references(v, scenes, algorithms)
    _check_pairs(v, scenes, algorithms, resolution)
    return Study(name=name, seed=seed, runs=runs, scenes=scenes, algorithms=algorithms,
                 resolution=resolution, threads=threads, retries=retries, text=text,
                 path=Path(source).resolve() if source is not None else None, data=data)


def _check_pairs(v: "_Validator", scenes: tuple[SceneSpec, ...], algorithms: tuple[AlgorithmSpec, ...],
                 resolution: tuple[int, int] | None) -> None:
    """What a backend needs of every scene and of the study (a scene file, a resolution), as the
    backend declares it (:attr:`RenderBackend.requires_scene_file`, :meth:`RenderBackend.uses_resolution`)."""
    from lterror.render import get_backend

    for i, a in enumerate(algorithms):
        backend = get_backend(a.renderer)
        for s in scenes:
            if backend.requires_scene_file and s.file is None:
                raise StudyError(f"{v.where}: algorithm[{i}] ({a.name!r}) uses renderer = \"{a.renderer}\", which "
                                 f"needs a scene file, but scene {s.name!r} is a built-in scene; give that "
                                 "scene a `file` the renderer reads")
        key = backend.uses_resolution(a.options)
        if key is not None and resolution is None:
            raise StudyError(f"{v.where}: algorithm[{i}].{key} uses the study's resolution ({{width}}/{{height}}) "
                             "but the study sets no resolution; add resolution = [width, height]")


def _parse_scene(v: "_Validator", t: dict[str, Any], i: int, base: Path) -> SceneSpec:
    at = f"scene[{i}]"
    name = v.string(t, "name", at, required=True)
    file = t.get("file")
    builtin = t.get("builtin")
    if file is not None:
        extra = set(t) - SCENE_KEYS
        if extra:
            raise StudyError(f"{v.where}: {at}.{sorted(extra)[0]} is not a key of a file scene; allowed "
                             f"keys: {', '.join(sorted(SCENE_KEYS - {'builtin'}))} (parameters are for "
                             "built-in scenes only)")
        if builtin is not None:
            raise StudyError(f"{v.where}: {at} has both `builtin` and `file`; give one of them")
        fpath = _path(v, t, "file", at, base)
        if not fpath.is_file():
            raise StudyError(f"{v.where}: {at}.file = {t['file']!r}: no such file ({fpath})")
        params: dict[str, Any] = {}
        builtin_name = None
    else:
        builtin_name = v.string(t, "builtin", at) if builtin is not None else name
        params = {k: val for k, val in t.items() if k not in SCENE_KEYS}
        _check_builtin(v, at, builtin_name, params, "builtin" if builtin is not None else "name")
        fpath = None
    reference, rendered = None, None
    if isinstance(t.get("reference"), dict):
        rendered = _parse_reference(v, t["reference"], f"{at}.reference")
    elif "reference" in t:
        if not isinstance(t["reference"], str):
            raise StudyError(f"{v.where}: {at}.reference = {t['reference']!r} must be a path string (an image) "
                             "or a table { algorithm = \"...\", spp = ..., runs = ... } (a reference lterror "
                             "renders: the mean of `runs` runs of that algorithm at `spp`)")
        reference = _path(v, t, "reference", at, base)
        if not reference.is_file():
            raise StudyError(f"{v.where}: {at}.reference = {t['reference']!r}: no such file ({reference})")
    return SceneSpec(name=name, slug=slugify(name), builtin=builtin_name, params=params, file=fpath,
                     reference=reference, rendered_reference=rendered)


def _parse_reference(v: "_Validator", t: dict[str, Any], at: str) -> ReferenceSpec:
    """The shape of a ``reference = { algorithm, spp, runs }`` table (the algorithm is checked
    against the study's in :func:`_resolve_references`)."""
    for key in t:
        if key not in REFERENCE_KEYS:
            raise StudyError(f"{v.where}: {at}.{key} is not a known key; allowed keys in a reference table: "
                             f"{', '.join(sorted(REFERENCE_KEYS))}")
    algorithm = v.string(t, "algorithm", at, required=True)
    if "spp" not in t:
        raise StudyError(f"{v.where}: {at}.spp is missing; give the reference runs' samples per pixel, an "
                         f"integer >= 1 and <= {MAX_COUNT}")
    spp = v.integer(t, "spp", at, minimum=1, maximum=MAX_COUNT)
    if "runs" not in t:
        raise StudyError(f"{v.where}: {at}.runs is missing; give the number of reference runs, an integer "
                         f">= 2 and <= {MAX_REFERENCE_RUNS} (their mean is the reference, their spread its "
                         "noise)")
    runs = t["runs"]
    if isinstance(runs, bool) or not isinstance(runs, int) or not 2 <= runs <= MAX_REFERENCE_RUNS:
        raise StudyError(f"{v.where}: {at}.runs = {runs!r} must be an integer >= 2 and <= {MAX_REFERENCE_RUNS} "
                         "(the reference's noise variance is estimated from the spread of its runs, which "
                         "needs at least 2)")
    timeout = v.seconds(t, "timeout", at, why="the longest a reference run may render; default: the "
                        "algorithm's timeout")
    return ReferenceSpec(algorithm=algorithm, spp=spp, runs=int(runs), timeout=timeout)


def _resolve_references(v: "_Validator", scenes: tuple[SceneSpec, ...],
                        algorithms: tuple[AlgorithmSpec, ...]) -> tuple[SceneSpec, ...]:
    """Check every rendered reference against the study: its algorithm exists and takes its spp,
    its seeds fit the layout, its files do not collide with another scene's."""
    from lterror.render import get_backend

    refs = [(i, s) for i, s in enumerate(scenes) if s.rendered_reference is not None]
    if not refs:
        return scenes
    names = [a.name for a in algorithms]
    for i, s in refs:
        r = s.rendered_reference
        at = f"scene[{i}].reference"
        if r.algorithm not in names:
            raise StudyError(f"{v.where}: {at}.algorithm = {r.algorithm!r} is not an [[algorithm]] of this study; "
                             f"allowed values: {', '.join(repr(n) for n in names)}")
        a = algorithms[names.index(r.algorithm)]
        options = reference_options(a, r)
        try:
            get_backend(a.renderer).validate(dict(options), threads=a.threads)
        except StudyError as exc:
            raise StudyError(f"{v.where}: {at}: algorithm {a.name!r} cannot render the reference at spp = "
                             f"{r.spp}: {exc}") from None
    # seeds: reference run idx of scene i is derive_seed(seed, P + i, idx), P = the number of pairs
    pairs = len(scenes) * len(algorithms)
    last = max(i for i, _ in refs)
    if pairs + last >= MAX_PAIRS:
        raise StudyError(f"{v.where}: scene[{last}].reference: {len(scenes)} scenes x {len(algorithms)} "
                         f"algorithms plus the rendered references need {pairs + last + 1} seed blocks, more "
                         f"than the {MAX_PAIRS} of the seed layout; split the study")
    owner: dict[str, str] = {}
    for i, s in refs:
        for name in (s.slug, *reference_files(s.slug).values()):
            if name in owner and owner[name] != s.name:
                raise StudyError(f"{v.where}: scene[{i}].reference: the reference files of scene {s.name!r} "
                                 f"and of scene {owner[name]!r} would share the name references/{name}; rename "
                                 "one of the scenes")
            owner[name] = s.name
    return scenes


def reference_options(algorithm: AlgorithmSpec, reference: ReferenceSpec) -> dict[str, Any]:
    """The ``[[algorithm]]`` table a rendered reference's runs use: the algorithm's, with the
    reference's ``spp`` as its budget (``target_seconds`` dropped) and its ``timeout`` if given."""
    options = {k: val for k, val in algorithm.options.items() if k != "target_seconds"}
    options["spp"] = reference.spp
    if reference.timeout is not None:
        options["timeout"] = reference.timeout
    return options


def reference_files(slug: str) -> dict[str, str]:
    """The files a rendered reference of the scene ``slug`` is written to, relative to
    ``DIR/references``: ``mean`` (EXR), ``variance`` (.npy, per channel), ``variance_luminance``
    (.npy, of the luminance) and ``meta`` (.json)."""
    return {"mean": f"{slug}.exr", "variance": f"{slug}.variance.npy",
            "variance_luminance": f"{slug}.variance-Y.npy", "meta": f"{slug}.json"}


def builtin_scene_names() -> list[str]:
    """Names of lterror's built-in scenes."""
    from lterror.scenes import BUILTIN_SCENES

    return sorted(BUILTIN_SCENES)


def _check_builtin(v: "_Validator", at: str, name: str, params: dict[str, Any], key: str) -> None:
    from lterror import scenes

    names = builtin_scene_names()
    if name not in names:
        raise StudyError(f"{v.where}: {at}.{key} = {name!r} is not a built-in scene; allowed values: "
                         f"{', '.join(names)} (or give a `file`, or `builtin` when `name` is a label)")
    try:
        scenes.builtin_scene(name, **params)
    except StudyError as exc:
        raise StudyError(f"{v.where}: {at}: {exc}") from None
    except (TypeError, ValueError, KeyError) as exc:
        raise StudyError(f"{v.where}: {at}: the built-in scene {name!r} does not accept these parameters "
                         f"({', '.join(sorted(params)) or 'none'}): {exc}") from None


def _parse_algorithm(v: "_Validator", t: dict[str, Any], i: int, study_threads: int | None) -> AlgorithmSpec:
    from lterror.render import BACKENDS, get_backend

    at = f"algorithm[{i}]"
    name = v.string(t, "name", at, required=True)
    if rung_of(name) is not None:
        raise StudyError(f"{v.where}: {at}.name = {name!r} has the form of a budget ladder's rung label "
                         f"(\"<name> @<multiple>x\"), which lterror gives the rungs; choose another name")
    renderer = v.string(t, "renderer", at, required=True)
    if renderer not in BACKENDS:
        raise StudyError(f"{v.where}: {at}.renderer = {renderer!r} is not known; allowed values: "
                         f"{', '.join(sorted(BACKENDS))}")
    try:
        backend = get_backend(renderer)
        backend.check_available()  # here, not in every run of every worker
    except (ImportError, LterrorError) as exc:
        raise StudyError(f"{v.where}: {at}.renderer = {renderer!r} is not available here: {exc}") from None
    v.unknown(t, ALGORITHM_KEYS | set(backend.option_keys), at)
    has_spp, has_target = "spp" in t, "target_seconds" in t
    if has_spp == has_target:
        raise StudyError(f"{v.where}: {at} ({name!r}) needs exactly one budget: either spp (a fixed sample "
                         "count) or target_seconds (a time per run, calibrated to an spp)"
                         + ("; it has both" if has_spp else "; it has neither"))
    spp = v.integer(t, "spp", at, minimum=1, maximum=MAX_COUNT) if has_spp else None
    target = v.seconds(t, "target_seconds", at)
    v.seconds(t, "timeout", at, why="the longest a run may render before it is stopped and counted failed")
    threads = v.integer(t, "threads", at, minimum=1, maximum=MAX_THREADS)
    if threads is None:
        threads = study_threads if study_threads is not None else int(backend.preferred_threads)
    if "max_depth" in t:
        v.integer(t, "max_depth", at, minimum=-1, maximum=MAX_COUNT)
        if t["max_depth"] == 0:
            raise StudyError(f"{v.where}: {at}.max_depth = 0 renders nothing; use -1 (unlimited) or >= 1")
    v.numbers_in_range(t, at)
    for key in ("integrator", "sampler"):
        if key in t:
            v.string(t, key, at)
    budgets = _parse_budgets(v, t, at, spp, target)
    table = {k: val for k, val in t.items() if k != "budgets"}
    try:
        backend.validate(dict(table), threads=threads)
    except StudyError as exc:
        key = getattr(exc, "key", None)  # an OptionError names its key; its message starts with it
        msg = f"{at}.{exc}" if key is not None and key in t else f"{at}: {exc}"
        raise StudyError(f"{v.where}: {msg} (algorithm {name!r})") from None
    spec = AlgorithmSpec(name=name, slug=slugify(name), renderer=renderer, options=table, spp=spp,
                         target_seconds=target, threads=threads, budgets=budgets)
    for m in budgets[1:]:  # each rung's budget must be one the backend renders
        try:
            backend.validate(dict(spec.rung(m).options), threads=threads)
        except StudyError as exc:
            raise StudyError(f"{v.where}: {at}.budgets: rung {m} ({'spp' if spp else 'target_seconds'} = "
                             f"{spec.rung(m).spp or spec.rung(m).target_seconds:g}) cannot be rendered: {exc} "
                             f"(algorithm {name!r})") from None
    return spec


def _parse_budgets(v: "_Validator", t: dict[str, Any], at: str, spp: int | None,
                   target: float | None) -> tuple[int, ...]:
    """``budgets = [1, 2, 4, 8]``: distinct integer multiples from 1 to MAX_MULTIPLE including 1,
    whose budgets fit (spp * m <= MAX_COUNT, target_seconds * m <= MAX_SECONDS); sorted."""
    if "budgets" not in t:
        return (1,)
    val = t["budgets"]
    why = (f"a list of distinct integers from 1 to {MAX_MULTIPLE} that includes 1 (multiples of the algorithm's "
           f"{'spp' if spp is not None else 'target_seconds'}; rung 1 is the algorithm itself), e.g. [1, 2, 4, 8]")
    if (not isinstance(val, list) or len(val) < 2
            or not all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= MAX_MULTIPLE for x in val)):
        raise StudyError(f"{v.where}: {at}.budgets = {val!r} must be {why}" +
                         ("; a ladder needs at least two rungs" if isinstance(val, list) and len(val) < 2 else ""))
    if len(set(val)) != len(val):
        dup = next(x for x in val if val.count(x) > 1)
        raise StudyError(f"{v.where}: {at}.budgets = {val!r} lists {dup} twice; it must be {why}")
    if 1 not in val:
        raise StudyError(f"{v.where}: {at}.budgets = {val!r} lacks 1; it must be {why}")
    top = max(val)
    if spp is not None and spp * top > MAX_COUNT:
        raise StudyError(f"{v.where}: {at}.budgets: rung {top} needs spp = {spp * top}, more than {MAX_COUNT}; "
                         "use smaller multiples or a smaller spp")
    if target is not None and target * top > MAX_SECONDS:
        raise StudyError(f"{v.where}: {at}.budgets: rung {top} needs target_seconds = {target * top:g}, more than "
                         f"{MAX_SECONDS:g}; use smaller multiples")
    return tuple(sorted(int(x) for x in val))


def _path(v: "_Validator", t: dict[str, Any], key: str, at: str, base: Path) -> Path:
    val = t[key]
    if not isinstance(val, str) or not val:
        raise StudyError(f"{v.where}: {at}.{key} = {val!r} must be a path string")
    p = Path(val).expanduser()
    return (p if p.is_absolute() else base / p).resolve()


class _Validator:
    def __init__(self, where: str):
        self.where = where

    def _key(self, at: str, key: str) -> str:
        return f"{at}.{key}" if at else key

    def unknown(self, table: dict[str, Any], allowed: set[str], at: str) -> None:
        for key in table:
            if key not in allowed:
                raise StudyError(f"{self.where}: {self._key(at, key)} is not a known key; allowed keys"
                                 f"{' in ' + at.split('[')[0] if at else ''}: {', '.join(sorted(allowed))}")

    def string(self, table, key, at, *, required=False):
        if key not in table:
            if required:
                raise StudyError(f"{self.where}: {self._key(at, key)} is missing; give a non-empty string")
            return None
        val = table[key]
        if not isinstance(val, str) or not val.strip():
            raise StudyError(f"{self.where}: {self._key(at, key)} = {val!r} must be a non-empty string")
        return val

    def integer(self, table, key, at, *, required=False, default=None, minimum=None, maximum=None):
        if key not in table:
            if required:
                raise StudyError(f"{self.where}: {self._key(at, key)} is missing; give an integer"
                                 + (f" >= {minimum}" if minimum is not None else ""))
            return default
        val = table[key]
        bounds = []
        if minimum is not None:
            bounds.append(f">= {minimum}")
        if maximum is not None:
            bounds.append(f"<= {maximum}")
        if (isinstance(val, bool) or not isinstance(val, int) or (minimum is not None and val < minimum)
                or (maximum is not None and val > maximum)):
            raise StudyError(f"{self.where}: {self._key(at, key)} = {val!r} must be an integer "
                             f"{' and '.join(bounds)}".rstrip())
        return int(val)

    def seconds(self, table, key, at, *, why: str = "") -> float | None:
        """An optional finite positive number of seconds up to MAX_SECONDS, as float (None when absent)."""
        if key not in table:
            return None
        val = table[key]
        if (isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val)
                or not 0 < val <= MAX_SECONDS):
            raise StudyError(f"{self.where}: {self._key(at, key)} = {val!r} must be a finite positive number of "
                             f"seconds, at most {MAX_SECONDS:g}" + (f" ({why})" if why else ""))
        return float(val)

    def numbers_in_range(self, table, at) -> None:
        """Every number of an [[algorithm]] table, whatever its key: integers fit a renderer's
        32-bit counts, floats are finite (TOML allows inf and nan)."""
        for key, val in table.items():
            if isinstance(val, bool):
                continue
            if isinstance(val, int) and not -MAX_COUNT - 1 <= val <= MAX_COUNT:
                raise StudyError(f"{self.where}: {self._key(at, key)} = {val!r} is out of range: integers in an "
                                 f"[[algorithm]] table must lie within +-{MAX_COUNT} (renderers take 32-bit counts)")
            if isinstance(val, float) and not math.isfinite(val):
                raise StudyError(f"{self.where}: {self._key(at, key)} = {val!r} must be a finite number")

    def tables(self, data, key):
        val = data.get(key)
        if val is None:
            raise StudyError(f"{self.where}: no [[{key}]] table; a study needs at least one")
        if not isinstance(val, list) or not val or not all(isinstance(t, dict) for t in val):
            raise StudyError(f"{self.where}: {key} must be one or more [[{key}]] tables")
        return val

    def unique_slugs(self, kind, names):
        seen: dict[str, str] = {}
        for i, n in enumerate(names):
            s = slugify(n)
            if s in seen:
                raise StudyError(f"{self.where}: {kind}[{i}].name = {n!r} gives the same folder name {s!r} "
                                 f"as {seen[s]!r}; give them names that differ in letters or digits")
            seen[s] = n
