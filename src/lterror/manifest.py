"""The study directory's manifest: ``DIR/manifest.sqlite``.

Tables
------
``runs``
    One row per (scene, algorithm, idx) that was rendered or attempted: ``scene``, ``algorithm``
    (the labels), ``idx``, ``seed``, ``spp``, ``seconds`` (the render call alone), ``path`` (POSIX,
    relative to DIR), ``status`` (``done`` or ``failed``), ``renderer``, ``renderer_version``,
    ``host``, ``timestamp`` (UTC ISO 8601), ``threads``, ``cpu_seconds``, ``error`` (last failure),
    ``attempts``, ``extra`` (JSON), ``scene_slug``, ``algorithm_slug``, ``bytes`` (the size of a
    done run's file, checked on resume; NULL in manifests made before it was recorded).
``pairs``
    Every (scene, algorithm) of the study in study order, with its folder and budget, and
    ``reference``: the scene's reference image (absolute, or relative to DIR for a reference
    lterror rendered: ``references/<scene slug>.exr``, set once that file is written).
``reference_runs``
    The runs of the references lterror renders itself (``[[scene]] reference = { algorithm, spp,
    runs }``), one row per (scene, idx), with the columns of ``runs`` (``algorithm`` is the
    algorithm they were rendered with). They are not runs of any pair: :meth:`Manifest.runs` does
    not return them (:meth:`Manifest.reference_runs` does), so the analysis never counts them. No
    seed occurs twice across ``runs`` and ``reference_runs``. Manifests made before this table
    existed are read as having no reference runs.
``study``
    Key/value: ``text`` (the study file's content), ``identity`` (JSON of what may not change on
    resume), ``source`` (the file's path), ``runs``, ``created``, ``updated``, ``references``
    (JSON: ``{scene: {algorithm, spp, runs[, timeout]}}`` of every rendered reference the study
    had, compared on resume).
``calibration``
    One row per calibrated (scene, algorithm): the target, the chosen spp, its measured seconds,
    every measurement, the concurrency it was measured under.

The database is in WAL mode (the rollback journal on a network file system, where WAL is unsafe:
``journal=``); every change is one transaction, so a reader (``lterror analyze``)
can read while ``generate`` writes, and a killed ``generate`` leaves it consistent. A run's row is
marked ``done`` only after its EXR exists (the runner's rule).

Readers open the database read-only (``mode=ro``), so a study on a read-only mount or in a folder
the reader may not write can be analysed. A WAL database needs its ``-shm`` index, which SQLite
cannot create in a read-only folder: there it is opened ``immutable`` (no locking, no index), which
is right because nothing can be writing it; but if a killed writer left a ``-wal`` file, its index
is read as it is (``mode=ro``), and failing that the database is read without the ``-wal`` content,
with a warning. A failed write (a full disk, a read-only folder) is a
:class:`~lterror.errors.StudyError` naming the manifest and the remedy; the transaction is rolled
back, so the manifest stays as it was.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sqlite3
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

from lterror.errors import StudyError, warn
from lterror.naming import algorithm_stem, slugify

__all__ = ["MANIFEST_NAME", "Manifest", "find_study_manifest"]

MANIFEST_NAME = "manifest.sqlite"  # StudyDir.MANIFEST
SCHEMA_VERSION = 3  # 2: runs.bytes; 3: reference_runs

#: the columns of a run's row, the same in ``runs`` and ``reference_runs``
_RUN_ROW = """
    scene TEXT NOT NULL, algorithm TEXT NOT NULL, idx INTEGER NOT NULL,
    seed INTEGER NOT NULL, spp INTEGER, seconds REAL, path TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
    renderer TEXT, renderer_version TEXT, host TEXT, timestamp TEXT,
    threads INTEGER, cpu_seconds REAL, error TEXT, attempts INTEGER NOT NULL DEFAULT 1,
    extra TEXT, scene_slug TEXT, algorithm_slug TEXT, bytes INTEGER,
"""

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs ({_RUN_ROW}    PRIMARY KEY (scene, algorithm, idx)
);
CREATE UNIQUE INDEX IF NOT EXISTS runs_seed ON runs (seed);
CREATE TABLE IF NOT EXISTS pairs (
    position INTEGER PRIMARY KEY, scene TEXT NOT NULL, algorithm TEXT NOT NULL,
    scene_slug TEXT NOT NULL, algorithm_slug TEXT NOT NULL, folder TEXT NOT NULL,
    renderer TEXT, spp INTEGER, target_seconds REAL, reference TEXT,
    UNIQUE (scene, algorithm)
);
CREATE TABLE IF NOT EXISTS reference_runs ({_RUN_ROW}    PRIMARY KEY (scene, idx)
);
CREATE UNIQUE INDEX IF NOT EXISTS reference_runs_seed ON reference_runs (seed);
CREATE TABLE IF NOT EXISTS study (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS calibration (
    scene TEXT NOT NULL, algorithm TEXT NOT NULL, target_seconds REAL NOT NULL,
    spp INTEGER NOT NULL, seconds REAL NOT NULL, measurements TEXT NOT NULL,
    workers INTEGER, threads INTEGER, host TEXT, renderer_version TEXT, timestamp TEXT,
    PRIMARY KEY (scene, algorithm)
);
"""

_RUN_COLUMNS = ("scene", "algorithm", "idx", "seed", "spp", "seconds", "path", "status", "renderer",
                "renderer_version", "host", "timestamp", "threads", "cpu_seconds", "error", "attempts",
                "extra", "scene_slug", "algorithm_slug", "bytes")


def now_utc() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def find_study_manifest(folder: str | Path) -> Path | None:
    """The ``manifest.sqlite`` in ``folder`` or the nearest of its parents, or None.

    This is how ``lterror analyze DIR/runs/<scene>/<algorithm>`` finds the study's spp and seconds.
    """
    from lterror.studydir import StudyDir

    study = StudyDir.containing(folder)
    return None if study is None else study.manifest_path


class Manifest:
    """Read (and, for the runner, write) a study's manifest.

    Parameters
    ----------
    path : path-like
        ``DIR/manifest.sqlite``, or the study folder ``DIR``.
    create : bool, optional
        Create the database (and its folder) if it does not exist; otherwise a missing manifest is a
        :class:`~lterror.errors.StudyError`.
    journal : {"auto", "wal", "delete"}, optional
        With ``create``: SQLite's journal. WAL needs shared memory between the processes that open
        the database, which a network file system (NFS, Lustre, GPFS, CIFS, ...) does not give, so
        ``"auto"`` uses the rollback journal (``"delete"``) where :func:`network_filesystem` says
        the folder is on one, and WAL elsewhere.
    """

    def __init__(self, path: str | Path, *, create: bool = False, journal: str = "auto"):
        p = Path(path)
        if p.is_dir() or (create and p.suffix != ".sqlite"):
            p = p / MANIFEST_NAME
        self.path = p
        self.root = p.parent
        self._create = create
        if create and p.is_symlink():
            raise StudyError(f"{p} is a symbolic link; lterror writes a study's manifest only inside its folder "
                             "and does not follow links; choose another --out folder")
        if not p.is_file():
            if not create:
                raise StudyError(f"{p}: no study manifest here; run `lterror generate STUDY.toml --out "
                                 f"{self.root}` first")
            p.parent.mkdir(parents=True, exist_ok=True)
        try:
            if create:
                self._db = sqlite3.connect(str(p), timeout=60.0, isolation_level=None)
                if journal not in JOURNALS:
                    raise StudyError(f"journal = {journal!r} is not known; allowed values: {', '.join(JOURNALS)}")
                if journal == "auto":
                    journal = "delete" if network_filesystem(p.parent) else "wal"
                self.journal = journal
                self._db.execute(f"PRAGMA journal_mode={journal.upper()}")
                self._db.execute("PRAGMA synchronous=FULL")
                with self._tx():
                    for stmt in _SCHEMA.split(";"):
                        if stmt.strip():
                            self._db.execute(stmt)
                    columns = {r[1] for r in self._db.execute("PRAGMA table_info(runs)")}
                    if "bytes" not in columns:  # a manifest made before sizes were recorded
                        self._db.execute("ALTER TABLE runs ADD COLUMN bytes INTEGER")
                    self._db.execute("INSERT OR REPLACE INTO study (key, value) VALUES ('schema', ?)",
                                     (str(SCHEMA_VERSION),))
            else:
                self._db = self._open_read_only(p)
            self._db.row_factory = sqlite3.Row
        except sqlite3.DatabaseError as exc:
            raise StudyError(self._problem(exc)) from None

    def _open_read_only(self, p: Path) -> sqlite3.Connection:
        folder_read_only = _read_only_folder(p.parent)
        wal = p.with_name(p.name + "-wal")
        has_wal = wal.is_file() and wal.stat().st_size > 0
        # immutable where nothing can write: a read-only folder, and no -wal a killed writer left
        db = _connect_ro(p, immutable=folder_read_only and not has_wal)
        try:
            db.execute("SELECT 1 FROM runs LIMIT 1")
        except sqlite3.OperationalError:
            if not (folder_read_only and has_wal):
                raise
            db.close()
            db = _connect_ro(p, immutable=True)
            db.execute("SELECT 1 FROM runs LIMIT 1")
            warn(f"{wal}: a write-ahead log that SQLite cannot use in a read-only folder; the runs recorded "
                 "last by the `lterror generate` that left it may be missing; copy the study to a writable "
                 "folder to see them")
        return db

    def _problem(self, exc: sqlite3.DatabaseError, *, writing: bool = False) -> str:
        """One line for a database fault: the manifest, what SQLite said, what to do."""
        text = str(exc)
        low = text.lower()
        writing = writing or "full" in low
        if "full" in low:
            remedy = ("the disk is full: free disk space and run `lterror generate` again (the runs done so far "
                      "are kept)")
        elif "readonly" in low or "read-only" in low:
            remedy = "its folder is read-only: choose a writable --out folder"
        elif "locked" in low or "busy" in low:
            remedy = "another process holds it locked; wait for it to finish"
        elif "unable to open" in low or "disk i/o" in low:
            remedy = ("check that the disk has free space and that the file and its folder can be read"
                      + (" and written" if self._create else ""))
        else:  # not a database, malformed, or no runs table
            remedy = ("it is not a study manifest lterror wrote, or it is damaged; lterror leaves it as it is"
                      + ("; choose another --out folder" if self._create else ""))
        what = "could not write the study manifest" if writing else "not a usable lterror manifest"
        return f"{self.path}: {what} ({text}); {remedy}"

    # -- plumbing -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _tx(self):
        """One write transaction; a database fault (a full disk) rolls it back and becomes a StudyError."""
        db = self._db
        try:
            db.execute("BEGIN IMMEDIATE")
            try:
                yield
            except BaseException:
                _rollback(db)
                raise
            db.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            _rollback(db)  # SQLite may have rolled back already (SQLITE_FULL)
            raise StudyError(self._problem(exc, writing=True)) from None

    def close(self) -> None:
        self._db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- reading --------------------------------------------------------------------------------

    def runs(self, scene: str | None = None, algorithm: str | None = None,
             status: str | None = "done") -> list[dict[str, Any]]:
        """Rows of ``runs`` as dicts, ordered by scene, algorithm and idx.

        ``scene`` and ``algorithm`` match the label or its slug (the folder name); ``status`` None
        gives every row. ``extra`` is decoded from JSON; ``path`` stays relative to :attr:`root`.
        """
        return self._select("runs", {"scene": scene, "algorithm": algorithm}, status, "scene, algorithm, idx")

    def reference_runs(self, scene: str | None = None, status: str | None = "done") -> list[dict[str, Any]]:
        """Rows of ``reference_runs`` (the runs of references lterror renders) as dicts, ordered by
        scene and idx; ``scene`` matches the label or its slug, ``status`` None gives every row.
        A manifest made before reference runs existed has none."""
        if not self._has_table("reference_runs"):
            return []
        return self._select("reference_runs", {"scene": scene}, status, "scene, idx")

    def _select(self, table: str, labels: dict[str, str | None], status: str | None, order: str) -> list[dict]:
        """Rows of a runs table as dicts: ``labels`` (column: value or None) match the label or its
        slug, ``status`` None gives every row; ``extra`` decoded from JSON."""
        where, args = [], []
        for column, value in labels.items():
            if value is not None:
                where.append(f"({column} = ? OR {column}_slug = ?)")
                args += [value, value]
        if status is not None:
            where.append("status = ?")
            args.append(status)
        sql = f"SELECT * FROM {table}" + (" WHERE " + " AND ".join(where) if where else "") + f" ORDER BY {order}"
        rows = []
        for r in self._db.execute(sql, args):
            d = dict(r)
            d["extra"] = json.loads(d["extra"]) if d.get("extra") else {}
            rows.append(d)
        return rows

    def _has_table(self, name: str) -> bool:
        return self._db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                                (name,)).fetchone() is not None

    def references(self) -> dict[str, dict[str, Any]]:
        """The rendered references this study has had, by scene: ``{scene: {algorithm, spp, runs}}``."""
        text = self.study_value("references")
        return json.loads(text) if text else {}

    def pairs(self) -> list[tuple[str, str]]:
        """(scene, algorithm) labels of the study, in study order (pairs with runs if no study info)."""
        rows = self._db.execute("SELECT scene, algorithm FROM pairs ORDER BY position").fetchall()
        if rows:
            return [(r[0], r[1]) for r in rows]
        rows = self._db.execute("SELECT scene, algorithm, MIN(rowid) AS first FROM runs "
                                "GROUP BY scene, algorithm ORDER BY first").fetchall()
        return [(r[0], r[1]) for r in rows]

    def pair_info(self) -> list[dict[str, Any]]:
        """The ``pairs`` table as dicts: labels, slugs, ``folder`` (relative), budget, reference."""
        return [dict(r) for r in self._db.execute("SELECT * FROM pairs ORDER BY position")]

    @staticmethod
    def relative_folder(scene: str, algorithm: str) -> str:
        """A pair's EXR folder relative to the study folder (POSIX form, as stored)."""
        from lterror.studydir import StudyDir

        return StudyDir.relative_run_folder(scene, algorithm)

    def folder(self, scene: str, algorithm: str) -> Path:
        """Absolute folder of a pair's EXRs."""
        return self.root / self.relative_folder(scene, algorithm)

    def study_value(self, key: str) -> str | None:
        row = self._db.execute("SELECT value FROM study WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def study_text(self) -> str | None:
        """The study file's content as last used by ``generate``."""
        return self.study_value("text")

    def calibration(self, scene: str, algorithm: str) -> dict[str, Any] | None:
        row = self._db.execute("SELECT * FROM calibration WHERE scene = ? AND algorithm = ?",
                               (scene, algorithm)).fetchone()
        if row is None:
            return None
        d = dict(row)
        d["measurements"] = json.loads(d["measurements"])
        return d

    # -- writing (the runner) -------------------------------------------------------------------

    def set_study(self, *, text: str, identity: dict[str, Any], runs: int, source: str | None,
                  pairs: Iterable[dict[str, Any]]) -> None:
        """Store the study's content and its pairs (replacing a previous version)."""
        ts = now_utc()
        with self._tx():
            values = {"text": text, "identity": json.dumps(identity, sort_keys=True), "runs": str(runs),
                      "source": source or "", "updated": ts}
            for k, val in values.items():
                self._db.execute("INSERT OR REPLACE INTO study (key, value) VALUES (?, ?)", (k, val))
            self._db.execute("INSERT OR IGNORE INTO study (key, value) VALUES ('created', ?)", (ts,))
            self._db.execute("DELETE FROM pairs")
            for pos, p in enumerate(pairs):
                self._db.execute(
                    "INSERT INTO pairs (position, scene, algorithm, scene_slug, algorithm_slug, folder, "
                    "renderer, spp, target_seconds, reference) VALUES (?,?,?,?,?,?,?,?,?,?)",
                    (pos, p["scene"], p["algorithm"], slugify(p["scene"]), algorithm_stem(p["algorithm"]),
                     p["folder"], p.get("renderer"), p.get("spp"), p.get("target_seconds"),
                     p.get("reference")))

    def set_pair_spp(self, scene: str, algorithm: str, spp: int) -> None:
        with self._tx():
            self._db.execute("UPDATE pairs SET spp = ? WHERE scene = ? AND algorithm = ?",
                             (spp, scene, algorithm))

    def record_run(self, *, scene: str, algorithm: str, idx: int, seed: int, path: str, status: str,
                   spp: int | None = None, seconds: float | None = None, renderer: str | None = None,
                   renderer_version: str | None = None, threads: int | None = None,
                   cpu_seconds: float | None = None, error: str | None = None,
                   extra: dict[str, Any] | None = None, host: str | None = None,
                   bytes: int | None = None) -> int:
        """Insert or update one run's row in one transaction; returns its attempt count.

        A ``done`` row keeps the attempt count and clears the error; ``failed`` increments it.
        ``bytes`` is the size of a done run's file (what a resume checks).
        """
        return self._record("runs", scene=scene, algorithm=algorithm, idx=idx, seed=seed, path=path,
                            status=status, spp=spp, seconds=seconds, renderer=renderer,
                            renderer_version=renderer_version, threads=threads, cpu_seconds=cpu_seconds,
                            error=error, extra=extra, host=host, bytes=bytes)

    def record_reference_run(self, *, scene: str, algorithm: str, idx: int, seed: int, path: str, status: str,
                             spp: int | None = None, seconds: float | None = None, renderer: str | None = None,
                             renderer_version: str | None = None, threads: int | None = None,
                             cpu_seconds: float | None = None, error: str | None = None,
                             extra: dict[str, Any] | None = None, host: str | None = None,
                             bytes: int | None = None) -> int:
        """:meth:`record_run` for run ``idx`` of ``scene``'s rendered reference (``algorithm``: the
        algorithm it is rendered with); returns its attempt count."""
        return self._record("reference_runs", scene=scene, algorithm=algorithm, idx=idx, seed=seed, path=path,
                            status=status, spp=spp, seconds=seconds, renderer=renderer,
                            renderer_version=renderer_version, threads=threads, cpu_seconds=cpu_seconds,
                            error=error, extra=extra, host=host, bytes=bytes)

    def _record(self, table: str, *, scene: str, algorithm: str, idx: int, seed: int, path: str, status: str,
                spp, seconds, renderer, renderer_version, threads, cpu_seconds, error, extra, host,
                bytes) -> int:
        if status not in ("done", "failed"):
            raise ValueError(f"status must be 'done' or 'failed', not {status!r}")
        reference = table == "reference_runs"
        key_where = "scene = ? AND idx = ?" if reference else "scene = ? AND algorithm = ? AND idx = ?"
        key_args = (scene, idx) if reference else (scene, algorithm, idx)
        what = f"reference run {scene}/{idx}" if reference else f"run {scene}/{algorithm}/{idx}"
        other = "runs" if reference else "reference_runs"
        with self._tx():
            old = self._db.execute(f"SELECT attempts, seed, status FROM {table} WHERE {key_where}",
                                   key_args).fetchone()
            if old is not None and old["seed"] != seed:
                raise StudyError(f"{self.path}: {what} was rendered with seed "
                                 f"{old['seed']}, not {seed}; the manifest does not belong to this study")
            if self._db.execute(f"SELECT 1 FROM {other} WHERE seed = ?", (seed,)).fetchone() is not None:
                raise StudyError(f"{self.path}: seed {seed} of {what} is already the seed of a "
                                 f"{'study run' if reference else 'reference run'}; the manifest does not "
                                 "belong to this study")
            attempts = (old["attempts"] if old is not None else 0) + 1
            row = dict(scene=scene, algorithm=algorithm, idx=idx, seed=seed, spp=spp, seconds=seconds,
                       path=path, status=status, renderer=renderer, renderer_version=renderer_version,
                       host=host or socket.gethostname(), timestamp=now_utc(), threads=threads,
                       cpu_seconds=cpu_seconds, error=error if status == "failed" else None,
                       attempts=attempts, extra=json.dumps(extra or {}, sort_keys=True, default=str),
                       scene_slug=slugify(scene), algorithm_slug=algorithm_stem(algorithm),
                       bytes=bytes if status == "done" else None)
            # an upsert on the key, not INSERT OR REPLACE, which would silently delete another run
            # holding the same seed instead of refusing it
            conflict = "(scene, idx)" if reference else "(scene, algorithm, idx)"
            updates = ", ".join(f"{c} = excluded.{c}" for c in _RUN_COLUMNS if c not in ("scene", "idx")
                                and (reference or c != "algorithm"))
            self._db.execute(f"INSERT INTO {table} ({', '.join(_RUN_COLUMNS)}) VALUES "
                             f"({', '.join('?' * len(_RUN_COLUMNS))}) ON CONFLICT {conflict} "
                             f"DO UPDATE SET {updates}", [row[c] for c in _RUN_COLUMNS])
        return attempts

    def forget_run(self, scene: str, algorithm: str, idx: int, reason: str = "output file missing") -> None:
        """Turn a ``done`` row whose file vanished or is damaged back into a failed one (it is
        rendered again, with its seed); ``reason`` becomes its error."""
        with self._tx():
            self._db.execute("UPDATE runs SET status = 'failed', error = ?, bytes = NULL "
                             "WHERE scene = ? AND algorithm = ? AND idx = ?", (reason, scene, algorithm, idx))

    def forget_reference_run(self, scene: str, idx: int, reason: str = "output file missing") -> None:
        """:meth:`forget_run` for run ``idx`` of ``scene``'s rendered reference."""
        with self._tx():
            self._db.execute("UPDATE reference_runs SET status = 'failed', error = ?, bytes = NULL "
                             "WHERE scene = ? AND idx = ?", (reason, scene, idx))

    def set_references(self, references: dict[str, dict[str, Any]]) -> None:
        """Store the rendered references' tables (``{scene: {algorithm, spp, runs}}``), merged into
        those stored before: a scene's entry stays once its runs may exist."""
        merged = {**self.references(), **references}
        with self._tx():
            self._db.execute("INSERT OR REPLACE INTO study (key, value) VALUES ('references', ?)",
                             (json.dumps(merged, sort_keys=True),))

    def set_scene_reference(self, scene: str, reference: str | None) -> None:
        """Set ``pairs.reference`` of every pair of ``scene`` (a rendered reference once written)."""
        with self._tx():
            self._db.execute("UPDATE pairs SET reference = ? WHERE scene = ?", (reference, scene))

    def save_calibration(self, *, scene: str, algorithm: str, target_seconds: float, spp: int,
                         seconds: float, measurements: list[dict[str, Any]], workers: int, threads: int,
                         renderer_version: str | None) -> None:
        with self._tx():
            self._db.execute(
                "INSERT OR REPLACE INTO calibration (scene, algorithm, target_seconds, spp, seconds, "
                "measurements, workers, threads, host, renderer_version, timestamp) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (scene, algorithm, target_seconds, spp, seconds, json.dumps(measurements), workers,
                 threads, socket.gethostname(), renderer_version, now_utc()))


JOURNALS = ("auto", "wal", "delete")
#: file system types (as /proc/mounts names them) on which SQLite's WAL is unsafe
NETWORK_FILESYSTEMS = ("nfs", "nfs4", "cifs", "smb3", "smbfs", "lustre", "gpfs", "beegfs", "ceph", "glusterfs",
                       "9p", "afs", "orangefs", "pvfs2", "panfs", "wekafs", "fuse.sshfs", "fuse.glusterfs",
                       "fuse.cephfs", "fuse.s3fs", "fuse.gcsfuse")


def network_filesystem(folder: str | Path, *, mounts: str | Path = "/proc/mounts") -> bool:
    """Whether ``folder`` is on a network file system: the type of the longest mount point that
    contains it, from ``/proc/mounts`` (False where that file does not exist: not Linux)."""
    try:
        lines = Path(mounts).read_text().splitlines()
    except OSError:
        return False
    target = os.path.realpath(folder)
    best, kind = "", ""
    for line in lines:
        fields = line.split()
        if len(fields) < 3:
            continue
        point = fields[1].replace("\\040", " ")
        inside = target == point or target.startswith(point.rstrip("/") + "/")
        if inside and len(point) >= len(best):
            best, kind = point, fields[2]
    return kind in NETWORK_FILESYSTEMS


def _rollback(db: sqlite3.Connection) -> None:
    if db.in_transaction:
        with contextlib.suppress(sqlite3.Error):
            db.execute("ROLLBACK")


def _read_only_folder(folder: Path) -> bool:
    """Whether nothing may write in ``folder``: a read-only mount (statvfs says so directly) or no
    write permission."""
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return True
    except OSError:
        pass
    return not os.access(folder, os.W_OK)


def _connect_ro(p: Path, *, immutable: bool) -> sqlite3.Connection:
    uri = p.resolve().as_uri() + "?mode=ro" + ("&immutable=1" if immutable else "")
    return sqlite3.connect(uri, uri=True, timeout=60.0, isolation_level=None)
