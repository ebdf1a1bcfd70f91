"""Crash-safe storage of the vehicle's parameter table and its stored missions (mission, fence, rally).

Every file is written atomically (:func:`write_atomic`): the new content goes to a temporary file in the same
directory, which is flushed and ``fsync``-ed, then ``os.replace``-d over the file, and the directory is
``fsync``-ed.  The previous good content is kept as ``FILE.bak``: before the replace, the current file is
hard-linked (copied where links are refused) to a temporary name, which becomes ``FILE.bak`` only after the
new file is in place.  A ``kill -9`` (or a power cut on a journalling file system) at any instant therefore
leaves ``FILE`` as the old or the new version and ``FILE.bak`` as the one before ``FILE`` (or the one before
that); stray temporaries (``.FILE.*.tmp``) are removed at the next start.

At start a file that does not pass its checks (truncated, checksum mismatch, unparsable, refused by its
owner) is refused with one line on stderr and ``FILE.bak`` is used if it passes; else the parameters stop
the start (the one-line error of a bad parameter file, exit 2) and the missions start empty.  (A parameter
file written by someone else, without the vehicle's header line, that does not load is the user's mistake:
the one-line error, exit 2, whatever the ``.bak``.)

The mission file (``mission.json`` beside the parameter file), UTF-8 JSON::

    {"format": "mars-missions", "version": 1,
     "missions": {"0": [ITEM, ...], "1": [...], "2": [...]},     # mission, fence, rally (MAV_MISSION_TYPE)
     "crc32": "0x1234abcd"}

where ITEM is an object with every ``vehicle_api.MissionItem`` field (seq, frame, command, current,
autocontinue, param1..param4, x, y, z, mission_type; ``NaN`` written as JSON's non-standard ``NaN``, which
Python reads back) and ``crc32`` is the CRC-32 (zlib) of the ``missions`` value serialised as
``json.dumps(missions, sort_keys=True, separators=(",", ":"))``.  On load every item is checked by the
navigator's own ``validate_item`` and each list by its ``set_mission`` (all or nothing over the three types).
The parameter file's format (MAVProxy ``NAME,VALUE`` with a checksummed end line) is
``autopilot.params.ParamStore.save``'s.

The navigator does no file I/O: :func:`attach_missions` restores the file into it and wraps the instance's
``set_mission`` so that every accepted upload or clear (whoever calls it: the GCS endpoint's mission protocol,
MISSION_CLEAR_ALL) is written at once.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import zlib
from collections.abc import Callable
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any, TextIO

MISSION_FORMAT = "mars-missions"
MISSION_VERSION = 1
MISSION_TYPES = (0, 1, 2)


class PersistError(ValueError):
    """A stored file that does not pass its checks (the message names the file and why)."""


def bak_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    return p.with_name(p.name + ".bak")


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass           # some file systems refuse a directory fsync; the replace is still atomic
    finally:
        os.close(fd)


def _tmp_name(path: Path, tag: str) -> Path:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{tag}.", suffix=".tmp")
    os.close(fd)
    return Path(tmp)


def _mode_for(path: Path) -> int:
    """The file's current permission bits, else what ``open`` would give a new file (0666 less the umask)."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0o022)
        os.umask(mask)
        return 0o666 & ~mask


def write_atomic(path: str | os.PathLike, data: bytes, backup: bool = True, mode: int | None = None) -> None:
    """Replace ``path`` by ``data`` atomically and durably; with ``backup`` the current file (when there is one)
    becomes ``path.bak`` once the new one is in place.  Pass ``backup=False`` when the current file is not
    known to be good (a good ``.bak`` is never replaced by a bad file).  ``mode``: the permission bits (default:
    the file's own, else 0666 less the umask)."""
    path = Path(path)
    d = path.parent
    fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{path.name}.", suffix=".tmp")
    link: Path | None = None
    try:
        os.fchmod(fd, _mode_for(path) if mode is None else mode)   # not mkstemp's 0600 unless asked
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if backup and path.exists():
            link = _tmp_name(path, "bak")
            link.unlink()
            try:
                os.link(path, link)                    # the old inode, no copy
            except OSError:
                with open(path, "rb") as src, open(link, "wb") as dst:
                    dst.write(src.read())
                    dst.flush()
                    os.fsync(dst.fileno())
        os.replace(tmp, path)
        _fsync_dir(d)
        if link is not None:
            os.replace(link, bak_path(path))
            link = None
            _fsync_dir(d)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        if link is not None:
            link.unlink(missing_ok=True)
        raise


def clean_temps(path: str | os.PathLike) -> int:
    """Remove the temporaries a killed writer of ``path`` left behind (call at start only); returns how many."""
    path = Path(path)
    n = 0
    try:
        for p in path.parent.glob(f".{path.name}.*.tmp"):
            p.unlink(missing_ok=True)
            n += 1
    except OSError:
        pass
    return n


def _say(log: TextIO | None, text: str) -> None:
    print(text, file=log if log is not None else sys.stderr, flush=True)


# ---- parameters -----------------------------------------------------------------------------------------

def load_params(store, path: str | os.PathLike, log: TextIO | None = None) -> int:
    """``store.load(path)``, falling back to ``path.bak`` when the file is refused as damaged (one line on
    ``log``, stderr by default): a file the vehicle wrote (its header line) that does not load, an empty or
    unreadable one.  A file someone else wrote (no header: MAVProxy, by hand) with a bad line is the user's
    mistake, not damage: its ``ParamFileError`` is raised as when neither file is good (a missing file is not
    an error: the parameters start at their defaults).  Afterwards changes are saved to ``path``; its ``.bak`` is replaced
    only by a file known good.  Returns how many values were applied."""
    from .params import ParamFileError

    path = Path(path)
    clean_temps(path)
    try:
        return store.load(path)
    except ParamFileError as exc:
        first = exc
    bak = bak_path(path)
    if not bak.exists() or not _damaged_own_file(path):
        raise first
    try:
        n = store.load(bak)
    except ParamFileError as exc:
        _say(log, f"autopilot: {first}; the backup is refused too ({exc})")
        raise first from None
    _say(log, f"autopilot: {first}; using the last good copy {bak} ({n} values)")
    store.path = path
    store.disk_good = False          # the next save does not rotate the bad file into .bak
    return n


def _damaged_own_file(path: Path) -> bool:
    from .params import FILE_HEADER

    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return True
    return not text.strip() or text.startswith(FILE_HEADER) or FILE_HEADER.startswith(text.strip())


# ---- missions -------------------------------------------------------------------------------------------

_ITEM_FIELDS: tuple[str, ...] = ()
_INT_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type")


def _item_fields() -> tuple[str, ...]:
    global _ITEM_FIELDS
    if not _ITEM_FIELDS:
        from .vehicle_api import MissionItem
        _ITEM_FIELDS = tuple(f.name for f in fields(MissionItem))
    return _ITEM_FIELDS


def _canon(missions: dict) -> bytes:
    return json.dumps(missions, sort_keys=True, separators=(",", ":")).encode()


def encode_missions(missions: dict[int, list]) -> bytes:
    """The mission file's bytes for ``{mission_type: [MissionItem, ...]}`` (missing types: empty)."""
    body = {str(t): [asdict(it) for it in missions.get(t, [])] for t in MISSION_TYPES}
    crc = zlib.crc32(_canon(body))
    doc = {"format": MISSION_FORMAT, "version": MISSION_VERSION, "missions": body, "crc32": f"0x{crc:08x}"}
    return (json.dumps(doc, indent=1) + "\n").encode()


def decode_missions(data: bytes, name: str = "mission file") -> dict[int, list]:
    """Parse and check a mission file (format, version, checksum, item fields); :class:`PersistError` if bad."""
    from .vehicle_api import MissionItem

    if not data.strip():
        raise PersistError(f"{name}: empty (truncated?)")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise PersistError(f"{name}: not a mission file (truncated or corrupt: {str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or doc.get("format") != MISSION_FORMAT:
        raise PersistError(f"{name}: not a {MISSION_FORMAT} file")
    if doc.get("version") != MISSION_VERSION:
        raise PersistError(f"{name}: version {doc.get('version')!r} unsupported (this build reads {MISSION_VERSION})")
    body = doc.get("missions")
    if not isinstance(body, dict) or sorted(body) != [str(t) for t in MISSION_TYPES]:
        raise PersistError(f"{name}: 'missions' must hold the types {', '.join(map(str, MISSION_TYPES))}")
    crc = f"0x{zlib.crc32(_canon(body)):08x}"
    if doc.get("crc32") != crc:
        raise PersistError(f"{name}: checksum mismatch (file says {doc.get('crc32')!r}, content {crc})")
    names = _item_fields()
    out: dict[int, list] = {}
    for t in MISSION_TYPES:
        items = body[str(t)]
        if not isinstance(items, list):
            raise PersistError(f"{name}: missions[{t}] is not a list")
        got = []
        for k, raw in enumerate(items):
            if not isinstance(raw, dict) or sorted(raw) != sorted(names):
                raise PersistError(f"{name}: missions[{t}][{k}]: expected the fields {', '.join(names)}")
            kw: dict[str, Any] = {}
            for f in names:
                v = raw[f]
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise PersistError(f"{name}: missions[{t}][{k}].{f} is not a number")
                if f in _INT_FIELDS:
                    if not (isinstance(v, int) or (math.isfinite(v) and v == int(v))):
                        raise PersistError(f"{name}: missions[{t}][{k}].{f} is not an integer")
                    v = int(v)
                else:
                    v = float(v)
                kw[f] = v
            it = MissionItem(**kw)
            if it.mission_type != t or it.seq != k:
                raise PersistError(f"{name}: missions[{t}][{k}]: seq {it.seq} / mission_type {it.mission_type}")
            got.append(it)
        out[t] = got
    return out


class MissionFile:
    """The stored missions of one vehicle: ``path`` (and ``path.bak``)."""

    def __init__(self, path: str | os.PathLike, log: TextIO | None = None):
        self.path = Path(path)
        self.log = log
        self.disk_good = False       # the file at ``path`` is known good (loaded or written here)
        self.saves = 0

    def save(self, missions: dict[int, list]) -> None:
        write_atomic(self.path, encode_missions(missions), backup=self.disk_good)
        self.disk_good = True
        self.saves += 1

    def read(self, path: Path) -> dict[int, list]:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise PersistError(f"{path}: cannot read ({exc.strerror or exc})") from None
        return decode_missions(data, str(path))

    def load(self, validate: Callable[[Any], Any] | None = None,
             apply: Callable[[dict[int, list]], str] | None = None) -> dict[int, list]:
        """The stored missions (every type; empty when there is no good file).  ``validate(item)`` returns a
        MissionResult (code 0 accepted); ``apply(missions)`` installs them and returns "" or why it refused
        (then nothing may stay applied).  A refused file is one line on the log, then ``.bak`` is tried."""
        clean_temps(self.path)
        empty: dict[int, list] = {t: [] for t in MISSION_TYPES}
        if not self.path.exists() and not bak_path(self.path).exists():
            return empty
        why = []
        for k, p in enumerate((self.path, bak_path(self.path))):
            if not p.exists():
                why.append(f"{p}: missing")
                continue
            try:
                missions = self.read(p)
                for t in MISSION_TYPES:
                    for it in missions[t]:
                        r = validate(it) if validate is not None else None
                        if r is not None and r.code != 0:
                            raise PersistError(f"{p}: type {t} item {it.seq} refused: {r.text or r.code}")
                if apply is not None:
                    reason = apply(missions)
                    if reason:
                        raise PersistError(f"{p}: refused: {reason}")
            except PersistError as exc:
                why.append(str(exc))
                continue
            self.disk_good = k == 0
            if k:
                _say(self.log, f"autopilot: {why[0]}; using the last good copy {p}")
            return missions
        _say(self.log, f"autopilot: {'; '.join(why)}; starting with no mission")
        return empty


def attach_missions(nav, path: str | os.PathLike, log: TextIO | None = None) -> MissionFile:
    """Restore the missions stored at ``path`` into the navigator ``nav`` (validated by its ``validate_item``
    and ``set_mission``), then save all three types there after every accepted ``nav.set_mission``.  A failed
    save keeps the mission in memory and says so on the log (the flight goes on)."""
    mf = MissionFile(path, log)
    set_mission = nav.set_mission

    def apply(missions: dict[int, list]) -> str:
        done = []
        for t in MISSION_TYPES:
            r = set_mission(missions[t], t)
            if r.code != 0:
                for u in done:
                    set_mission([], u)
                return f"type {t}: {r.text or r.code}"
            done.append(t)
        return ""

    mf.load(nav.validate_item, apply)

    def set_mission_and_save(items, mission_type: int = 0):
        r = set_mission(items, mission_type)
        if r.code == 0:
            try:
                mf.save({t: nav.mission(t) for t in MISSION_TYPES})
            except OSError as exc:
                _say(mf.log, f"autopilot: mission not saved to {mf.path}: {exc.strerror or exc}")
        return r

    nav.set_mission = set_mission_and_save
    return mf
