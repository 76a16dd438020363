"""What ``generate`` did: :class:`GenerateSummary` and its lines."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["GenerateSummary"]


@dataclass
class GenerateSummary:
    """What ``generate`` did.

    ``failed`` lists the runs still failed at the end (dicts with ``scene``, ``algorithm``,
    ``idx``, ``seed``, ``attempts``, ``error``); ``calibrations`` one dict per calibrated pair
    (``scene``, ``algorithm``, ``target_seconds``, ``spp``, ``seconds``, ``cached``,
    ``measurements``); ``damaged`` the done runs found missing or damaged on resume and rendered
    again (dicts with ``scene``, ``algorithm``, ``idx``, ``seed``, ``problem``).

    ``references`` has one dict per reference lterror renders (``[[scene]] reference = {...}``):
    ``scene``, ``algorithm``, ``spp``, ``runs``, ``done``, ``rendered`` (now), ``skipped``,
    ``mean`` (its EXR relative to DIR once written, else None) and ``written`` (now). Reference
    runs are not counted in ``total``/``done``/``rendered``/``skipped`` (those are the study's
    runs); those that failed after all retries are in ``failed`` with ``"reference": True``
    (``algorithm`` is the one they are rendered with), damaged ones in ``damaged`` likewise.
    """

    out: Path
    study: str
    total: int
    done: int
    rendered: int
    skipped: int
    failed: list[dict[str, Any]] = field(default_factory=list)
    calibrations: list[dict[str, Any]] = field(default_factory=list)
    swept: list[Path] = field(default_factory=list)
    damaged: list[dict[str, Any]] = field(default_factory=list)
    references: list[dict[str, Any]] = field(default_factory=list)
    verified: bool = False
    workers: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return (not self.failed and self.done == self.total
                and all(r["done"] == r["runs"] and r["mean"] is not None for r in self.references))

    def format(self) -> str:
        lines = [f"study {self.study!r}: {self.done}/{self.total} runs done in {self.out} "
                 f"({self.rendered} rendered now, {self.skipped} already done, {self.workers} workers, "
                 f"{self.seconds:.1f} s)"]
        if self.swept:
            lines.append(f"swept {len(self.swept)} partial file(s) left by an interrupted run")
        if self.damaged:
            lines.append(_damage_note(self.damaged, self.verified))
            lines += [f"  {_run_label(d)} #{d['idx']} (seed {d['seed']}): {d['problem']}"
                      for d in self.damaged[:10]]
            if len(self.damaged) > 10:
                lines.append(f"  ... and {len(self.damaged) - 10} more")
        for c in self.calibrations:
            lines.append(f"calibrated {c['scene']}/{c['algorithm']}: target {c['target_seconds']:g} s -> "
                         f"{c['spp']} spp ({c['seconds']:.3f} s measured"
                         + (", cached)" if c["cached"] else f", {len(c['measurements'])} measurements)"))
        for r in self.references:
            line = (f"reference of {r['scene']}: {r['runs']} runs at {r['spp']} spp ({r['algorithm']}), "
                    f"{r['done']} done ({r['rendered']} rendered now)")
            if r["mean"] is not None and r["done"] == r["runs"]:
                line += (f" -> {r['mean']} (mean; " + ("written now" if r["written"] else "up to date")
                         + ", with its per-pixel variance and a .json beside it)")
            elif r["mean"] is not None:
                line += f"; {r['mean']} is still the mean of fewer runs"
            lines.append(line)
        if self.failed:
            lines.append(f"{len(self.failed)} run(s) failed after all retries (run `lterror generate` again "
                         "to retry them with the same seeds):")
            for f in self.failed[:20]:
                err = [ln for ln in (f["error"] or "").strip().splitlines() if ln.strip()]
                msg = err[0] if err else ""
                if len(err) > 1:
                    msg += " ... " + err[-1].strip()
                lines.append(f"  {_run_label(f)} #{f['idx']} (seed {f['seed']}, "
                             f"{f['attempts']} attempts): {msg}")
            if len(self.failed) > 20:
                lines.append(f"  ... and {len(self.failed) - 20} more (see the manifest's runs table)")
        return "\n".join(lines)


def _run_label(d: dict[str, Any]) -> str:
    return f"reference of {d['scene']} ({d['algorithm']})" if d.get("reference") else f"{d['scene']}/{d['algorithm']}"


def _damage_note(damaged: list[dict[str, Any]], verified: bool) -> str:
    how = "size, header or full decode" if verified else "size or header"
    return f"{len(damaged)} done run(s) were missing or damaged ({how}) and rendered again with their own seeds"
