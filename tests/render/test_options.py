"""Backends describe themselves: declared options (keys, checks, documentation), structured errors
naming the key, the algorithm's facts, and what a backend needs of a study. No renderer runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lterror.errors import StudyError
from lterror.render import BACKENDS, get_backend
from lterror.render.base import SAMPLER_KINDS, Option, OptionError, options_markdown
from lterror.study import parse_study

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.mark.parametrize("renderer", sorted(BACKENDS))
def test_option_keys_are_the_declared_options(renderer):
    backend = get_backend(renderer)
    keys = [o.key for o in backend.options]
    assert len(keys) == len(set(keys)) and backend.option_keys == frozenset(keys)
    for o in backend.options:
        if o.default is not None:
            assert o.accepts(o.default), (o.key, o.default)  # a default is an allowed value


@pytest.mark.parametrize("renderer,table,key", [
    ("mitsuba", {"pixel_filter": "lanczos"}, "pixel_filter"),
    ("mitsuba", {"rr_depth": 0}, "rr_depth"),
    ("mitsuba", {"variant": 1}, "variant"),
    ("luxcore", {"sampler": "independent"}, "sampler"),
    ("luxcore", {"integrator": "vcm", "alpha": 1.0}, "alpha"),
    ("luxcore", {"sampler": "metropolis", "burnin_in_seconds": "yes"}, "burnin_in_seconds"),
    ("luxcore", {"alpha": 0.5}, "alpha"),  # a vcm key without vcm
    ("command", {"command": ["sh", "{out}", "{seed}", "{spp}"], "output": "png"}, "output"),
    ("command", {"command": ["sh", "{out}", "{seed}", "{spp}"], "env": {"A": 1}}, "env"),
    ("command", {"command": ["sh", "{out}", "{seed}", "{spp}"], "sampler_kind": "sobol"}, "sampler_kind"),
    ("command", {"command": "sh"}, "command"),
])
def test_validation_errors_carry_the_key(renderer, table, key):
    with pytest.raises(OptionError) as exc:
        get_backend(renderer).validate(table)
    assert exc.value.key == key and str(exc.value).startswith(key)
    assert isinstance(exc.value, StudyError)


def test_a_study_names_the_key_from_the_error_not_its_wording():
    text = ('name = "t"\nseed = 1\nruns = 2\n[[scene]]\nname = "cornell"\n[[algorithm]]\nname = "a"\n'
            'renderer = "mitsuba"\nspp = 4\n')
    with pytest.raises(StudyError, match=r"algorithm\[0\]\.pixel_filter = 'lanczos' is not allowed"):
        parse_study(text + 'pixel_filter = "lanczos"\n')
    # a problem that is no key's of the table: "algorithm[0]: ..."
    lux = text.replace('"mitsuba"', '"luxcore"') + 'sampler = "metropolis"\n'
    with pytest.raises(StudyError, match=r"algorithm\[0\]: threads = 2 "):
        parse_study(lux.replace("runs = 2\n", "runs = 2\nthreads = 2\n") + "large_step_rate = 0.05\n")


def test_option_checks_and_words():
    o = Option("x", "number", 0.5, minimum=0, maximum=1, open=True)
    assert o.allowed() == "a number in (0, 1)"
    assert o.accepts(0.5) and not o.accepts(0) and not o.accepts(1) and not o.accepts(True)
    assert not o.accepts(float("nan"))
    d = Option("d", "integer", minimum=2, also=(-1,))
    assert d.allowed() == "an integer >= 2 or -1 (unlimited)"
    assert d.accepts(-1) and d.accepts(2) and not d.accepts(1) and not d.accepts(2.0)
    with pytest.raises(OptionError, match=r"^d = 0 is not allowed for the r renderer \(why\); allowed values: an "
                       r"integer >= 2 or -1"):
        d.check(0, "r", "why")


FACTS = [
    ("mitsuba", {}, dict(integrator="path", sampler="independent", sampler_kind="independent",
                         consistent_biased=False)),
    ("mitsuba", {"sampler": "orthogonal"}, dict(integrator="path", sampler="orthogonal", sampler_kind="qmc",
                                                consistent_biased=False)),
    ("luxcore", {}, dict(integrator="path", sampler="random", sampler_kind="independent", consistent_biased=False)),
    ("luxcore", {"integrator": "vcm", "sampler": "sobol"}, dict(integrator="vcm", sampler="sobol", sampler_kind="qmc",
                                                                consistent_biased=True)),
    ("luxcore", {"integrator": "bdpt", "sampler": "metropolis"},
     dict(integrator="bdpt", sampler="metropolis", sampler_kind="markov_chain", consistent_biased=False)),
    ("luxcore", {"sampler": "nonsense"}, dict(integrator="path", sampler="nonsense", sampler_kind=None,
                                              consistent_biased=False)),
    ("command", {"command": ["x"]}, dict(integrator=None, sampler=None, sampler_kind=None, consistent_biased=None)),
    ("cycles", {}, dict(integrator="path", sampler="blue_noise", sampler_kind="qmc", consistent_biased=False)),
    ("cycles", {"denoise": "oidn"}, dict(integrator="path+oidn", sampler="blue_noise", sampler_kind="qmc",
                                         consistent_biased=True)),
    ("command", {"command": ["x"], "sampler": "zsobol", "sampler_kind": "qmc"},
     dict(integrator=None, sampler="zsobol", sampler_kind="qmc", consistent_biased=None)),
]


@pytest.mark.parametrize("renderer,table,facts", FACTS)
def test_facts(renderer, table, facts):
    got = get_backend(renderer).facts(table)
    assert got == facts
    assert got["sampler_kind"] in (*SAMPLER_KINDS, None)


def test_every_declared_sampler_has_a_kind():
    for renderer in ("mitsuba", "luxcore", "cycles"):
        backend = get_backend(renderer)
        for sampler in backend.option("sampler").choices:
            for integrator in backend.option("integrator").choices:
                f = backend.facts({"sampler": sampler, "integrator": integrator})
                assert f["sampler_kind"] in SAMPLER_KINDS and isinstance(f["consistent_biased"], bool)


def test_what_a_backend_needs_of_the_study():
    cmd = get_backend("command")
    assert cmd.requires_scene_file and not get_backend("mitsuba").requires_scene_file
    assert cmd.uses_resolution({"command": ["r", "--w={width}"]}) == "command"
    assert cmd.uses_resolution({"command": ["r", "{{width}}"]}) is None  # a literal brace, not a placeholder
    assert get_backend("mitsuba").uses_resolution({}) is None


@pytest.mark.parametrize("renderer,doc", [("luxcore", "luxcore.md"), ("mitsuba", "scenes.md"), ("cycles", "cycles.md")])
def test_documented_options_are_the_declared_ones(renderer, doc):
    """The docs hold each backend's generated table (options_markdown) between markers."""
    text = (DOCS / doc).read_text()
    m = re.search(rf"<!-- options: {renderer} -->\n(.*?)<!-- /options -->", text, re.S)
    assert m, f"docs/{doc} has no <!-- options: {renderer} --> table"
    assert m.group(1) == options_markdown(get_backend(renderer)), (
        "regenerate it: python -c 'from lterror.render import get_backend; from lterror.render.base import "
        f"options_markdown; print(options_markdown(get_backend(\"{renderer}\")))'")


# ------------------------------------------------------------------------------------------
# process-global renderer state, for long-lived workers serving many studies


def test_luxcore_errors_quote_their_own_sessions_log():
    """LuxCore has one log handler per process: a session's messages quote only the lines logged
    since it began, never an earlier session's."""
    from lterror.render.luxcore import loader

    loader._log_handler("an earlier session's failure")
    mark = loader.log_mark()
    assert loader.recent_log(mark) == ""
    loader._log_handler("this session's line\n")
    assert loader.recent_log(mark) == "this session's line"
    assert "earlier" in loader.recent_log(0)


def test_libllvm_detection_is_shared_not_mitsubas():
    """The command backend's DRJIT_LIBLLVM_PATH comes from lterror.render.llvm, without importing
    the Mitsuba backend (or Dr.Jit)."""
    import subprocess
    import sys

    code = ("import sys; from lterror.render.command import _usable_llvm; _usable_llvm(); "
            "print(sorted(m for m in sys.modules if m.startswith(('lterror.render.mitsuba', 'drjit', 'mitsuba'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    from lterror.render import llvm, mitsuba

    assert mitsuba.configure_llvm is llvm.configure_llvm  # the old import path still works
