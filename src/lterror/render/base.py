"""The one small interface every renderer backend implements.

A backend object lives in one worker process and serves one (scene, algorithm) pair: it loads the
scene once (:meth:`RenderBackend.prepare`), renders an untimed warm-up, then renders many seeds.
The study runner never needs to know which renderer is behind it.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from lterror.errors import RenderError, StudyError

#: what :meth:`RenderBackend.facts` says about an algorithm's samples
SAMPLER_KINDS = ("independent", "qmc", "markov_chain")

#: the facts of an algorithm (:meth:`RenderBackend.facts`), recorded in each run's ``extra``
FACT_KEYS = ("integrator", "sampler", "sampler_kind", "consistent_biased")


class OptionError(StudyError):
    """An ``[[algorithm]]`` option a backend refuses, with the key it is about.

    ``key`` is the table's key at fault (``None`` when the problem is not one key's, e.g. the
    study's ``threads``); the message then starts with that key as written in the table
    (``"max_depth = 0 is not allowed ..."``), so a study reader can name it
    ``algorithm[i].max_depth = 0 ...`` without parsing the text.
    """

    def __init__(self, key: str | None, message: str):
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class Option:
    """One key of an ``[[algorithm]]`` table a backend understands: its type, allowed values and
    default, the single place from which the backend's ``option_keys``, its basic validation and
    its documentation (:func:`options_markdown`) come.

    kind : ``"choice"`` (one of ``choices``), ``"integer"``, ``"number"`` (int or float, finite),
        ``"boolean"``, ``"string"``, ``"strings"`` (a non-empty list of strings), ``"table"`` (of
        strings). ``minimum``/``maximum`` bound integers and numbers (``open`` makes both bounds
        strict); ``also`` lists further allowed values (``-1``: unlimited).
    default : the value used when the key is absent (``None``: none, or what ``default_doc`` says).
    applies : when the key applies, in words (``"sampler = metropolis"``); checked by the backend.
    hint : added to the allowed values in messages (``"samples, not spp"``).
    """

    key: str
    kind: str
    default: Any = None
    doc: str = ""
    choices: tuple[str, ...] = ()
    minimum: float | None = None
    maximum: float | None = None
    open: bool = False
    also: tuple[Any, ...] = ()
    applies: str = ""
    hint: str = ""
    default_doc: str = ""

    def allowed(self) -> str:
        """The allowed values in words, as messages and the documentation give them."""
        if self.kind == "choice":
            text = ", ".join(self.choices)
        elif self.kind == "boolean":
            text = "true, false"
        elif self.kind in ("integer", "number"):
            noun = "an integer" if self.kind == "integer" else "a number"
            lo, hi = self.minimum, self.maximum
            if lo is not None and hi is not None:
                text = f"{noun} in {'(' if self.open else '['}{lo:g}, {hi:g}{')' if self.open else ']'}"
            elif lo is not None:
                text = f"{noun} {'>' if self.open else '>='} {lo:g}"
            elif hi is not None:
                text = f"{noun} {'<' if self.open else '<='} {hi:g}"
            else:
                text = noun
            text += "".join(f" or {v}" + (" (unlimited)" if v == -1 else "") for v in self.also)
        elif self.kind == "strings":
            text = "a non-empty list of strings"
        elif self.kind == "table":
            text = "a table of strings"
        else:
            text = "a non-empty string"
        return f"{text} ({self.hint})" if self.hint else text

    def accepts(self, value: Any) -> bool:
        """Whether ``value`` has this option's type and lies in its allowed values."""
        if value in self.also and not isinstance(value, bool):
            return True
        if self.kind == "choice":
            return isinstance(value, str) and value in self.choices
        if self.kind == "boolean":
            return isinstance(value, bool)
        if self.kind in ("integer", "number"):
            if isinstance(value, bool) or not isinstance(value, int if self.kind == "integer" else (int, float)):
                return False
            if not math.isfinite(value):
                return False
            if self.minimum is not None and (value <= self.minimum if self.open else value < self.minimum):
                return False
            return not (self.maximum is not None and (value >= self.maximum if self.open else value > self.maximum))
        if self.kind == "strings":
            return isinstance(value, list) and bool(value) and all(isinstance(v, str) for v in value)
        if self.kind == "table":
            return isinstance(value, dict) and all(isinstance(v, str) for v in value.values())
        return isinstance(value, str) and bool(value)

    def check(self, value: Any, renderer: str, why: str = "") -> Any:
        """``value`` if this option accepts it, else an :class:`OptionError` naming the key."""
        if not self.accepts(value):
            why = f" ({why})" if why else ""
            raise OptionError(self.key, f"{self.key} = {value!r} is not allowed for the {renderer} renderer{why}; "
                                        f"allowed values: {self.allowed()}")
        return value

    def document(self) -> str:
        """``default`` in words, for the documentation."""
        if self.default_doc:
            return self.default_doc
        if self.default is None:
            return "none"
        if isinstance(self.default, bool):
            return "true" if self.default else "false"
        if isinstance(self.default, str):
            return f'"{self.default}"'
        return f"{self.default:_}".replace("_", " ") if isinstance(self.default, int) else f"{self.default:g}"


@dataclass
class RenderResult:
    """One finished run.

    image : float32 ``(H, W, 3)`` linear radiance, first row on top, no tone mapping, no filter
        beyond the pixel box.
    seconds : wall time of the render call alone (what the run's ``seconds`` in the manifest is).
    cpu_seconds : CPU time the render used (process CPU time for in-process renderers, child CPU
        time for command-line renderers).
    threads : threads the render used.
    spp : the budget actually rendered (a backend may overshoot the request: record the real one).
    extra : backend-specific facts to record in the manifest (e.g. burn-in spp and seconds).
    """

    image: np.ndarray
    seconds: float
    cpu_seconds: float
    threads: int
    spp: int
    extra: dict[str, Any] = field(default_factory=dict)


class RenderBackend(abc.ABC):
    """A renderer behind lterror's study runner.

    Subclasses set :attr:`name` and implement the abstract methods. ``algorithm`` is the study's
    ``[[algorithm]]`` table as a dict (``name``, ``renderer``, ``integrator``, ``sampler``,
    ``max_depth``, ``spp`` or ``target_seconds``, and renderer-specific keys). ``scene`` is either a
    built-in :class:`lterror.scenes.Scene` or a :class:`pathlib.Path` to the renderer's own scene
    file.
    """

    name: ClassVar[str]
    #: every key of an ``[[algorithm]]`` table this backend reads, declared once (types, allowed
    #: values, defaults): :attr:`option_keys`, the basic checks of :meth:`check_options` and
    #: :func:`options_markdown` come from it
    options: ClassVar[tuple[Option, ...]] = ()
    #: keys of an ``[[algorithm]]`` table this backend understands: those of :attr:`options`
    #: (set for each subclass from them)
    option_keys: ClassVar[frozenset[str]] = frozenset()
    #: whether every scene must be a renderer's own scene file (``[[scene]] file = ...``)
    requires_scene_file: ClassVar[bool] = False
    #: whether the worker renders each new budget once, untimed, before timing it (Dr.Jit may
    #: compile a kernel per budget); off for backends whose every run starts from scratch
    warm_per_budget: ClassVar[bool] = True
    #: threads per run this renderer wants when neither the [[algorithm]] table nor the study
    #: sets ``threads`` (Cycles: 2, since a one-thread Cycles render keeps two OS threads busy)
    preferred_threads: ClassVar[int] = 1

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "options" in cls.__dict__:
            cls.option_keys = frozenset(o.key for o in cls.options)

    @classmethod
    def option(cls, key: str) -> Option:
        """The declared :class:`Option` ``key``."""
        for o in cls.options:
            if o.key == key:
                return o
        raise KeyError(key)

    @classmethod
    def value(cls, algorithm: dict[str, Any], key: str) -> Any:
        """``algorithm[key]``, or the declared option's default."""
        return algorithm.get(key, cls.option(key).default)

    @classmethod
    def check_options(cls, algorithm: dict[str, Any], keys: Any = None) -> None:
        """Check the declared type and allowed values of each option in ``algorithm`` (only those
        in ``keys`` if given; absent keys are not checked), raising :class:`OptionError`."""
        for o in cls.options:
            if (keys is None or o.key in keys) and o.key in algorithm:
                o.check(algorithm[o.key], cls.name)

    @classmethod
    @abc.abstractmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        """Raise :class:`OptionError` (a :class:`lterror.errors.StudyError`) naming the key and
        the allowed values.

        ``threads`` is the study's threads per run, for options that only work with some counts.
        """

    @classmethod
    def facts(cls, algorithm: dict[str, Any]) -> dict[str, Any]:
        """What the algorithm of this ``[[algorithm]]`` table is, in renderer-neutral terms, as
        recorded in every run's ``extra`` and read by the report (per-second rules):

        ``integrator``, ``sampler``: the names it renders with (defaults filled in);
        ``sampler_kind``: ``"independent"`` (independent samples: error falls as 1/time), ``"qmc"``
        (stratified or low-discrepancy point sets) or ``"markov_chain"`` (each run holds a chain's
        start-up), ``None`` when unknown; ``consistent_biased``: whether the estimator is biased
        but consistent (vertex merging, photon mapping), ``None`` when unknown.

        Never validates: an unknown value gives ``None`` facts.
        """
        return {"integrator": algorithm.get("integrator"), "sampler": algorithm.get("sampler"),
                "sampler_kind": None, "consistent_biased": None}

    @classmethod
    def uses_resolution(cls, algorithm: dict[str, Any]) -> str | None:
        """The key of ``algorithm`` that passes the study's ``resolution`` to the renderer, so that
        the study must set one (``None``: the scene's own size will do)."""
        return None

    @classmethod
    def check_available(cls) -> None:
        """Raise :class:`lterror.errors.RenderError` with the install command when the renderer
        cannot run on this machine (its package is missing or does not load). Called when a study
        is read, so that a missing renderer is one message instead of a failure of every run."""

    @classmethod
    @abc.abstractmethod
    def version(cls) -> str:
        """Renderer name and version, e.g. ``"mitsuba 3.6.4 (llvm_ad_rgb)"``."""

    @abc.abstractmethod
    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int],
                threads: int) -> None:
        """Load the scene for this algorithm once; ``resolution`` is ``(width, height)``."""

    def warmup(self) -> None:
        """Render once, untimed, so JIT compilation and caches do not count in the first run."""
        self.render(seed=0, spp=1)

    @abc.abstractmethod
    def render(self, *, seed: int, spp: int) -> RenderResult:
        """Render one independent run with this seed and budget."""

    def close(self) -> None:
        """Release the renderer's resources."""

    def abort(self) -> None:
        """Kill at once whatever the backend runs outside this process and remove its temporary
        files. Called from another thread when the worker is being stopped (it exits right after),
        possibly in the middle of :meth:`render`; in-process renderers have nothing to do."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def options_markdown(backend: type[RenderBackend]) -> str:
    """A Markdown table of a backend's declared options (key, allowed values, default, what it
    is), as the documentation shows it."""
    rows = ["| key | allowed values | default | |", "|---|---|---|---|"]
    for o in backend.options:
        doc = o.doc + (f" ({o.applies} only)" if o.applies else "")
        rows.append(f"| `{o.key}` | {o.allowed()} | {o.document()} | {doc} |")
    return "\n".join(rows) + "\n"


def check_scene(scene: Any) -> None:
    """Refuse a neutral scene whose meshes name a material it does not define."""
    for m in scene.meshes:
        if m.material not in scene.materials:
            raise RenderError(f"scene {scene.name!r}: mesh {m.name!r} uses material {m.material!r}, "
                              f"which is not in the scene's materials ({', '.join(scene.materials)})")


def check_render_request(seed: Any, spp: Any, *, seed_limit: int, renderer: str) -> None:
    """Refuse a render call whose seed is not an integer in ``[0, seed_limit)`` (a power of two:
    the renderer's seed width) or whose spp is not a positive integer."""
    if not (isinstance(seed, int) and 0 <= seed < seed_limit):
        raise RenderError(f"seed = {seed!r}: {renderer} takes seeds in [0, 2^{seed_limit.bit_length() - 1})")
    if not (isinstance(spp, int) and spp >= 1):
        raise RenderError(f"spp = {spp!r}: need a positive integer")
