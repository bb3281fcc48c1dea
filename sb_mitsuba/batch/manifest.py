"""The manifest of ``stylebrush batch``: a TOML file of jobs, read and validated once.

Every key of a job is a ``stylebrush run`` option with dashes as underscores (``scene``,
``mesh``, ``texture``, ``guide``, ``style``/``styles``, ``style_mask_texture``,
``style_image_mask``, ``shape``, ``unwrap``, ``preset``, ``config``, ``no_previews`` and every
:class:`~sb_mitsuba.config.Config` field), plus ``name`` (the output subfolder) and the Ray
request ``cpus``/``gpus``. Top-level keys are defaults for every job; relative paths are
relative to the manifest's folder. An optional ``[cross]`` table makes the cross product of
``assets`` and ``styles``::

    preset = "preview"
    [[jobs]]
    name = "spot-starry"
    scene = "scenes/spot/spot.xml"
    styles = ["scenes/styles/starry_night.jpg"]

    [cross]
    assets = [{name = "spot", scene = "scenes/spot/spot.xml"},
              {name = "bob", scene = "scenes/bob/bob.xml"}]
    styles = ["scenes/styles/starry_night.jpg", {name = "wave", styles = ["wave.jpg"]}]
    exclude = ["bob-wave"]          # job names are <asset>-<style>

Owns parsing and validation (structure, types, ranges; messages name the manifest line and
key). Must not look at the input files themselves: a missing or corrupt input fails its job
when it runs, not the whole batch.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import PRESETS, Config, make_config
from ..errors import InputError

#: Keys of a job that are input paths (resolved against the manifest's folder).
PATH_KEYS = ("scene", "mesh", "texture", "guide", "style_mask_texture", "config")
#: Keys that are lists of input paths (a single string is accepted too).
PATH_LIST_KEYS = ("style", "style_image_mask")
BOOL_KEYS = ("unwrap", "no_previews")
#: Keys that are lists of names (a single string is accepted too): a scene's shape ids.
NAME_LIST_KEYS = ("shape",)
#: Keys of the batch itself, not of ``run``.
BATCH_KEYS = ("name", "cpus", "gpus")
CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(Config))
ALIASES = {"styles": "style", "style_image_masks": "style_image_mask"}
KNOWN_KEYS = (BATCH_KEYS + PATH_KEYS + PATH_LIST_KEYS + NAME_LIST_KEYS + BOOL_KEYS + ("preset",)
              + CONFIG_KEYS + tuple(ALIASES))



@dataclass
class Job:
    """One run of the batch: its name, ``run`` options (absolute paths) and Ray request."""

    name: str
    options: dict[str, Any]
    cpus: float | None = None  # None: the batch's --cpus-per-job
    gpus: float | None = None  # None: the batch's --gpus-per-job, else 1 if the cluster has GPUs
    line: int | None = None  # manifest line where the job starts (for messages)


class _Locator:
    """Finds the manifest line of a key (tomllib reports positions only for syntax errors)."""

    _header = re.compile(r"^\s*\[\[?\s*([^\]\s]+)\s*\]\]?")

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.sections: list[tuple[str, int]] = []  # (header name, 0-based line)
        for i, ln in enumerate(self.lines):
            m = self._header.match(ln)
            if m:
                self.sections.append((m.group(1), i))

    def _span(self, section: str | None, index: int) -> tuple[int, int]:
        if section is None:
            return 0, self.sections[0][1] if self.sections else len(self.lines)
        hits = [k for k, (name, _) in enumerate(self.sections) if name == section]
        if index >= len(hits):
            hits = [k for k, (name, _) in enumerate(self.sections)
                    if name.split(".")[0] == section.split(".")[0]]
            index = 0
        if not hits:
            return 0, len(self.lines)
        k = hits[index]
        end = self.sections[k + 1][1] if k + 1 < len(self.sections) else len(self.lines)
        return self.sections[k][1], end

    def line(self, section: str | None, index: int = 0, key: str | None = None,
             nth: int = 0) -> int | None:
        """1-based line of ``key`` (its ``nth`` occurrence) in the ``index``-th ``[[section]]``
        (None: top level); the section's header line when the key is not found."""
        a, b = self._span(section, index)
        if key is not None:
            pat = re.compile(rf"(^|[\s{{,]){re.escape(key)}\s*=")
            seen = 0
            for i in range(a, b):
                if pat.search(self.lines[i]):
                    if seen == nth:
                        return i + 1
                    seen += 1
        if section is None:
            return None
        return a + 1


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)


def _check_options(opts: dict[str, Any], base: Path, where: str,
                   at: Callable[[str], int | None], manifest: Path) -> dict[str, Any]:
    """Validate one job's (or the defaults') keys; returns them with aliases folded and paths
    made absolute. Raises InputError naming the manifest line and key."""

    def fail(key: str, msg: str) -> None:
        ln = at(key)
        loc = f"{manifest}:{ln}" if ln else str(manifest)
        raise InputError(f"{loc}: {where}: key '{key}' {msg}")

    out: dict[str, Any] = {}
    for key, val in opts.items():
        if key not in KNOWN_KEYS:
            import difflib

            near = difflib.get_close_matches(key, KNOWN_KEYS, n=1)
            fail(key, "is not a `run` option" + (f"; did you mean '{near[0]}'?" if near else
                                                 "; see `stylebrush run --help` (dashes as "
                                                 "underscores)"))
        k = ALIASES.get(key, key)
        if k in out:
            fail(key, f"repeats '{k}'; give one of them")
        if k in PATH_KEYS:
            if not isinstance(val, str) or not val:
                fail(key, f"must be a path string, got {_type_name(val)}")
            out[k] = str((base / val).resolve()) if not Path(val).is_absolute() else val
        elif k in PATH_LIST_KEYS:
            vals = [val] if isinstance(val, str) else val
            if not isinstance(vals, list) or not all(isinstance(v, str) and v for v in vals):
                fail(key, f"must be a path or an array of paths, got {_type_name(val)}")
            out[k] = [str((base / v).resolve()) if not Path(v).is_absolute() else v
                      for v in vals]
        elif k in NAME_LIST_KEYS:
            vals = [val] if isinstance(val, str) else val
            if not isinstance(vals, list) or not all(isinstance(v, str) and v for v in vals):
                fail(key, f"must be a name or an array of names, got {_type_name(val)}")
            out[k] = list(vals)
        elif k in BOOL_KEYS:
            if not isinstance(val, bool):
                fail(key, f"must be true or false, got {val!r}")
            out[k] = val
        elif k == "preset":
            if val not in PRESETS:
                fail(key, f"= {val!r} is not a preset; expected one of {', '.join(PRESETS)}")
            out[k] = val
        elif k == "name":
            if not isinstance(val, str) or not val.strip() or "/" in val or "\\" in val \
                    or val.startswith(".") or val != val.strip():
                fail(key, f"= {val!r} is not a usable folder name (non-empty, no slashes, not "
                          "starting with '.', no surrounding spaces)")
            out[k] = val
        elif k in ("cpus", "gpus"):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or val < 0:
                fail(key, f"= {val!r} must be a number >= 0")
            out[k] = float(val)
        else:  # a Config field: check type and range alone, so the message names this key
            try:
                make_config("paper", **{k: val})
            except InputError as e:
                fail(key, str(e).removeprefix("config: "))
            out[k] = val
    return out


def _style_label(spec: dict[str, Any]) -> str:
    return spec.get("name") or "+".join(Path(s).stem for s in spec.get("style", []))


def parse_manifest(path: str | Path) -> list[Job]:
    """Read and validate a manifest. Returns its jobs in order (explicit ``[[jobs]]`` first,
    then the cross product, asset-major).

    Raises:
        InputError: unreadable file, TOML syntax, unknown keys, wrong types, out-of-range
            values, duplicate or missing names, no scene/style: the message starts with
            ``MANIFEST:LINE:`` and names the key.
    """
    import tomllib

    manifest = Path(path)
    try:
        text = manifest.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"manifest {manifest} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"manifest {manifest} cannot be read: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        line = m.group(1) if m else str(max(1, len(text.splitlines())))  # "at end of document"
        raise InputError(f"{manifest}:{line}: not valid TOML: {e}") from None
    loc = _Locator(text)
    base = manifest.resolve().parent

    top = {k: v for k, v in data.items() if k not in ("jobs", "cross")}
    defaults = _check_options(top, base, "defaults", lambda k: loc.line(None, 0, k), manifest)
    if "name" in defaults:
        raise InputError(f"{manifest}:{loc.line(None, 0, 'name')}: defaults: key 'name' "
                         "belongs in each [[jobs]] table, not at the top level")

    specs: list[tuple[dict[str, Any], int | None, str]] = []
    jobs_raw = data.get("jobs", [])
    if not isinstance(jobs_raw, list) or not all(isinstance(j, dict) for j in jobs_raw):
        raise InputError(f"{manifest}:{loc.line(None, 0, 'jobs')}: 'jobs' must be an array of "
                         "tables ([[jobs]])")
    for i, raw in enumerate(jobs_raw):
        where = f"jobs[{i}]" + (f" ({raw['name']!r})" if isinstance(raw.get("name"), str)
                                else "")
        opts = _check_options(raw, base, where, lambda k, i=i: loc.line("jobs", i, k),
                              manifest)
        if "name" not in opts:
            raise InputError(f"{manifest}:{loc.line('jobs', i)}: {where}: key 'name' is "
                             "missing; every job needs a name (its output subfolder)")
        specs.append((opts, loc.line("jobs", i), where))

    cross = data.get("cross")
    if cross is not None:
        cl = loc.line("cross") or loc.line(None, 0, "cross")
        if not isinstance(cross, dict):
            raise InputError(f"{manifest}:{cl}: 'cross' must be a table ([cross])")
        extra = sorted(set(cross) - {"assets", "styles", "exclude"})
        if extra:
            raise InputError(f"{manifest}:{loc.line('cross', 0, extra[0])}: cross: key "
                             f"'{extra[0]}' is unknown; expected assets, styles, exclude")
        parts = {}
        for part in ("assets", "styles"):
            items = cross.get(part)
            if not isinstance(items, list) or not items:
                raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: cross: key "
                                 f"'{part}' must be a non-empty array")
            checked = []
            for j, it in enumerate(items):
                if part == "styles" and isinstance(it, str):
                    it = {"style": [it]}
                if not isinstance(it, dict):
                    raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: cross."
                                     f"{part}[{j}] must be a table (or, for styles, a path)")
                where = f"cross.{part}[{j}]"
                o = _check_options(it, base, where,
                                   lambda k, part=part, j=j: loc.line(
                                       "cross", 0, k) or loc.line(f"cross.{part}", j, k),
                                   manifest)
                if part == "assets" and not (o.get("scene") or o.get("mesh")):
                    raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: {where}: "
                                     "needs 'scene' or 'mesh'")
                if part == "assets" and "name" not in o:
                    src = o.get("scene") or o.get("mesh")
                    o["name"] = Path(src).stem
                if part == "styles" and "style" not in o:
                    raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: {where}: "
                                     "needs 'styles'")
                checked.append(o)
            parts[part] = checked
        exclude = cross.get("exclude", [])
        if not isinstance(exclude, list) or not all(isinstance(x, str) for x in exclude):
            raise InputError(f"{manifest}:{loc.line('cross', 0, 'exclude') or cl}: cross: key "
                             "'exclude' must be an array of job names")
        made = set()
        for a in parts["assets"]:
            for s in parts["styles"]:
                name = f"{a['name']}-{_style_label(s)}"
                made.add(name)
                if name in exclude:
                    continue
                opts = {**{k: v for k, v in a.items() if k != "name"},
                        **{k: v for k, v in s.items() if k != "name"}, "name": name}
                specs.append((opts, cl, f"cross job {name!r}"))
        unknown = sorted(set(exclude) - made)
        if unknown:
            raise InputError(f"{manifest}:{loc.line('cross', 0, 'exclude') or cl}: cross: "
                             f"exclude names {unknown}, which the cross product does not make; "
                             f"it makes {sorted(made)}")

    if not specs:
        raise InputError(f"{manifest}: no jobs; add [[jobs]] tables or a [cross] table")
    jobs: list[Job] = []
    seen: dict[str, int | None] = {}
    for opts, line, where in specs:
        merged = {**defaults, **opts}
        name = merged.pop("name")
        at = f"{manifest}:{line}" if line else str(manifest)
        if name in seen:
            raise InputError(f"{at}: {where}: name {name!r} is used twice (also line "
                             f"{seen[name]}); names are output folders and must be unique")
        seen[name] = line
        if not (merged.get("scene") or merged.get("mesh")):
            raise InputError(f"{at}: {where}: needs 'scene' (or 'mesh' and 'texture')")
        if merged.get("scene") and merged.get("mesh"):
            raise InputError(f"{at}: {where}: give 'scene' or 'mesh', not both")
        if not merged.get("style"):
            raise InputError(f"{at}: {where}: needs 'styles' (one or more style images)")
        cfg_over = {k: merged[k] for k in CONFIG_KEYS if k in merged}
        try:
            make_config(merged.get("preset", "paper"), **cfg_over)
        except InputError as e:
            raise InputError(f"{at}: {where}: {e}") from None
        cpus = merged.pop("cpus", None)
        gpus = merged.pop("gpus", None)
        jobs.append(Job(name, merged, cpus=cpus, gpus=gpus, line=line))
    return jobs
