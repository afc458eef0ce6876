"""Campaign results: one CSV row per flight, shard parts and their merge, statistics.

Statistics (all deterministic, no resampling):

* win rate of a run against the baseline: the fraction of variations where its cost sum is
  lower (ties count half), with the Wilson score interval at 95 %;
* cost ratio run / baseline per variation: median with a 95 % distribution-free interval from
  the binomial order statistics, and the 5th/95th percentiles;
* per run and sweep point: completion rate (Wilson), cost and cross-track-error percentiles;
* a sweep: the median cost per value with its interquartile band and the value with the lowest
  median (the recommendation), per run;
* failure detectors (:mod:`.detectors`): per run and point, how many flights looped, stalled,
  turned around or excursion over its limit, percentiles of the time over ideal and of the excursion;
  and the worst flights of each run (:func:`worst_flights`) with the command that flies one
  again alone.
"""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np

from ..validation import ConfigError
from .engine import FLIGHT_METRICS
from .planner import COLUMNS, LABELS
from .replay import replay_command
from .spec import MAX_FLIGHTS

Z95 = 1.959963984540054
_INT = {"flight", "variation", "point", "seed", "samples", "n_legs", "loops"}
_BOOL = {"completed", "stalled", "turned_around", "excursion_exceeded", "acquired"}
_STR = {"run", "controller", "wind_model", "family"}
N_WORST = 3   # worst flights named per run


def write_csv(rows, path: str) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow(["" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c])
                        for c in COLUMNS])


_REQUIRED = {"flight", "variation", "run", "controller", "point", "cost_sum", "completed"}


def _parse_int(v: str) -> int:
    """An integer of ASCII digits with an optional minus (``int()`` also takes ``1_0`` and other scripts' digits)."""
    if not (v.isascii() and v.lstrip("-").isdigit() and len(v) <= 25):
        raise ValueError
    return int(v)


def _cell(c: str, v: str):
    if c == "path":
        return v
    if v == "":
        if c in _REQUIRED:
            raise ValueError("empty")
        return None
    if c in _STR:
        return v
    if c in _BOOL:
        if v not in ("True", "False"):
            raise ValueError("expected True or False")
        return v == "True"
    if c in _INT:
        try:
            return _parse_int(v)
        except ValueError:
            raise ValueError("expected an integer") from None
    try:
        return float(v)
    except ValueError:
        raise ValueError("expected a number") from None


def read_csv(path: str) -> list:
    """The rows of a campaign ``flights.csv``; a row that is not one the campaign writes (its column
    count, a value that does not parse, an empty required value) raises :class:`ConfigError` naming
    the file, the line, the column and the value."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rd = csv.reader(fh)
            head = next(rd, None)
            if head is None or tuple(head) != COLUMNS:
                raise ConfigError(f"campaign part: {path!r} is not a campaign flights CSV (header {head!r:.200})")
            rows = []
            for line in rd:
                where = f"campaign part: {path!r} line {rd.line_num}"
                if len(line) != len(COLUMNS):
                    raise ConfigError(f"{where}: expected {len(COLUMNS)} columns, got {len(line)}")
                r = {}
                for c, v in zip(COLUMNS, line):
                    try:
                        r[c] = _cell(c, v)
                    except ValueError as exc:
                        raise ConfigError(f"{where}: {c}: {exc}, got {v[:40]!r}") from None
                rows.append(r)
            return rows
    except OSError as exc:
        raise ConfigError(f"campaign part: cannot read {path!r} ({exc.strerror})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"campaign part: {path!r} is not a campaign flights CSV ({exc})") from None


def write_part(result: dict, outdir: str) -> dict:
    """``flights.csv`` and ``part.json`` (the shard's meta data) into ``outdir``."""
    os.makedirs(outdir, exist_ok=True)
    write_csv(result["rows"], os.path.join(outdir, "flights.csv"))
    with open(os.path.join(outdir, "part.json"), "w", encoding="utf-8") as fh:
        json.dump(result["meta"], fh, indent=1)
    return result["meta"]


def _json_kind(v) -> str:
    for t, name in ((bool, "a boolean"), (dict, "an object"), (list, "a list"), (str, "a string"),
                    ((int, float), "a number")):
        if isinstance(v, t):
            return name
    return "null" if v is None else type(v).__name__


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_meta(meta, where: str = "part.json") -> dict:
    """A part's ``part.json`` as :func:`write_part` writes it, field by field (:class:`ConfigError`
    naming ``where``, the field and the value)."""
    if not isinstance(meta, dict):
        raise ConfigError(f"campaign part: {where}: expected a JSON object, got {_json_kind(meta)}")

    def bad(key, what):
        v = meta[key]
        return ConfigError(f"campaign part: {where}: {key}: expected {what}, got {json.dumps(v)[:80]}")

    for key in ("campaign", "digest", "scenario", "preset", "flights", "shard", "variations", "runs", "sweep",
                "wall_time_s", "n_flights"):
        if key not in meta:
            raise ConfigError(f"campaign part: {where}: {key}: missing")
    for key in ("campaign", "digest", "scenario", "preset"):
        if not isinstance(meta[key], str):
            raise bad(key, "a string")
    for key in ("device", "solver"):
        if meta.get(key) is not None and not isinstance(meta[key], str):
            raise bad(key, "a string")
    flights = meta["flights"]
    if not (_is_int(flights) and 1 <= flights <= MAX_FLIGHTS):
        raise bad("flights", f"an integer in [1, {MAX_FLIGHTS}]")
    sh = meta["shard"]
    if not (isinstance(sh, list) and len(sh) == 2 and all(map(_is_int, sh)) and 0 <= sh[0] < sh[1] <= flights):
        raise bad("shard", f"[i, n] with integers 0 <= i < n <= flights ({flights})")
    var = meta["variations"]
    want = range(sh[0], flights, sh[1])
    if not (isinstance(var, list) and len(var) == len(want) and all(_is_int(v) for v in var) and var == list(want)):
        raise bad("variations", f"the variations of shard {sh[0]}/{sh[1]} of {flights} "
                                f"({', '.join(map(str, want[:3]))}{', ...' if len(want) > 3 else ''})")
    runs = meta["runs"]
    if not (isinstance(runs, list) and runs and all(isinstance(r, str) and r for r in runs)
            and len(set(runs)) == len(runs)):
        raise bad("runs", "a non-empty list of distinct run names")
    paths = meta.get("paths")
    if paths is not None and not (isinstance(paths, list) and paths and all(isinstance(p, str) for p in paths)
                                  and len(set(paths)) == len(paths)):
        raise bad("paths", "a non-empty list of distinct path names")
    if meta.get("baseline") is not None and meta["baseline"] not in runs:
        raise bad("baseline", f"null or one of the runs ({', '.join(runs)[:80]})")
    sweep = meta["sweep"]
    if not isinstance(sweep, dict):
        raise bad("sweep", "an object {parameter: [values]}")
    for k, vals in sweep.items():
        if not (isinstance(vals, list) and vals and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                       and math.isfinite(v) for v in vals)):
            raise ConfigError(f"campaign part: {where}: sweep.{k[:40]}: expected a non-empty list of finite "
                              f"numbers, got {json.dumps(vals)[:80]}")
    w = meta["wall_time_s"]
    if not (isinstance(w, (int, float)) and not isinstance(w, bool) and math.isfinite(w) and w >= 0):
        raise bad("wall_time_s", "a finite number >= 0")
    if not (_is_int(meta["n_flights"]) and meta["n_flights"] >= 0):
        raise bad("n_flights", "an integer >= 0")
    return meta


def check_part(meta: dict, rows: list, where: str = "part", csv_where: str = "flights.csv") -> None:
    """The rows of a part against its meta data: each row's variation one of the part's, its run and
    path among the campaign's, each flight once, as many rows as ``n_flights``."""
    check_meta(meta, where)
    var, runs = set(meta["variations"]), set(meta["runs"])
    paths = set(meta.get("paths") or [""])
    seen = set()
    for k, r in enumerate(rows):
        line = f"campaign part: {csv_where} line {k + 2}"
        if r["variation"] not in var:
            raise ConfigError(f"{line}: variation: {r['variation']} is not one of the part's "
                              f"(shard {meta['shard'][0]}/{meta['shard'][1]})")
        if r["run"] not in runs:
            raise ConfigError(f"{line}: run: {r['run'][:40]!r} is not one of the campaign's runs")
        if r["path"] not in paths:
            raise ConfigError(f"{line}: path: {r['path'][:40]!r} is not one of the campaign's paths")
        if r["flight"] in seen:
            raise ConfigError(f"campaign part: {csv_where}: flight {r['flight']} appears more than once")
        seen.add(r["flight"])
    if meta["n_flights"] != len(rows):
        raise ConfigError(f"campaign part: {where}: n_flights: {meta['n_flights']}, but {csv_where} has "
                          f"{len(rows)} rows")


def read_part(d: str) -> dict:
    """A shard part directory (``part.json``, ``flights.csv``), validated (:func:`check_part`)."""
    meta_p = os.path.join(d, "part.json")
    try:
        with open(meta_p, encoding="utf-8") as fh:
            meta = json.load(fh)
    except OSError as exc:
        raise ConfigError(f"campaign part: cannot read {meta_p!r} ({exc.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"campaign part: {meta_p!r} is not valid JSON ({getattr(exc, 'msg', exc)})") from None
    except RecursionError:
        raise ConfigError(f"campaign part: {meta_p!r} is not valid JSON (nested too deeply)") from None
    check_meta(meta, repr(meta_p))
    csv_p = os.path.join(d, "flights.csv")
    rows = read_csv(csv_p)
    check_part(meta, rows, repr(meta_p), repr(csv_p))
    return {"meta": meta, "rows": rows}


# Fields every part of one campaign shares (the digest covers the campaign file; these are what a
# merge reads from the first part, so a part that differs in them is refused).
_SHARED = ("campaign", "scenario", "preset", "flights", "runs", "paths", "baseline", "sweep")


def merge_parts(parts) -> dict:
    """Merge shard parts (``{"rows", "meta"}`` each) of one campaign into the whole campaign's result.

    Refuses parts of different campaigns (digest, or a field of :data:`_SHARED`), a missing or
    repeated shard, and duplicate flights."""
    if not parts:
        raise ConfigError("merge: no parts given")
    for k, p in enumerate(parts):
        check_meta(p["meta"], f"part {k + 1}")
    m0 = parts[0]["meta"]
    n = m0["shard"][1]
    seen = {}
    for p in parts:
        m = p["meta"]
        if m["digest"] != m0["digest"]:
            raise ConfigError(f"merge: part of campaign {m['campaign']!r} (digest {m['digest']}) does not belong "
                              f"with {m0['campaign']!r} (digest {m0['digest']})")
        for key in _SHARED:
            if m.get(key) != m0.get(key):
                raise ConfigError(f"merge: shard {m['shard'][0]}/{m['shard'][1]}: {key} "
                                  f"{json.dumps(m.get(key))[:80]} differs from the first part's "
                                  f"{json.dumps(m0.get(key))[:80]}")
        if m["shard"][1] != n:
            raise ConfigError(f"merge: shard {m['shard'][0]}/{m['shard'][1]} mixed with shards of {n}")
        i = m["shard"][0]
        if i in seen:
            raise ConfigError(f"merge: shard {i}/{n} given twice")
        seen[i] = m
    missing = sorted(set(range(n)) - set(seen))  # n <= flights (check_meta)
    if missing:
        raise ConfigError(f"merge: shard(s) {', '.join(f'{i}/{n}' for i in missing[:10])}"
                          f"{', ...' if len(missing) > 10 else ''} missing")
    rows = sorted((r for p in parts for r in p["rows"]), key=lambda r: r["flight"])
    fl = [r["flight"] for r in rows]
    if len(set(fl)) != len(fl):
        raise ConfigError("merge: a flight appears in more than one part")
    meta = dict(m0, shard=[0, 1], variations=sorted(v for m in seen.values() for v in m["variations"]),
                n_flights=len(rows), wall_time_s=sum(m["wall_time_s"] for m in seen.values()), merged_from=n)
    return {"rows": rows, "meta": meta}


# -- statistics -----------------------------------------------------------------------------------
def wilson(k: float, n: int, z: float = Z95):
    """Wilson score interval ``(p, lo, hi)`` of ``k`` successes in ``n`` trials."""
    if n <= 0:
        return None, None, None
    p = k / n
    den = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, max(0.0, c - h), min(1.0, c + h)


def median_ci(x, z: float = Z95):
    """Median and its 95 % distribution-free interval (binomial order statistics)."""
    x = np.sort(np.asarray(x, dtype=float))
    n = x.size
    if n == 0:
        return None, None, None
    lo = int(max(0, math.floor(n / 2 - z * math.sqrt(n) / 2)))
    hi = int(min(n - 1, math.ceil(n / 2 + z * math.sqrt(n) / 2)))
    return float(np.median(x)), float(x[lo]), float(x[hi])


def _pct(x, qs=(5, 25, 50, 75, 95)):
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs}


def _key(r):
    return r.get("path", ""), r["run"], r["point"]


def _order(meta):
    runs, paths = meta["runs"], meta.get("paths") or [""]
    return lambda kv: (paths.index(kv[0][0]), runs.index(kv[0][1]), kv[0][2])


def aggregate(rows, meta: dict) -> dict:
    """The campaign's summary (JSON-ready): per run/point, comparisons with the baseline, sweeps."""
    runs = meta["runs"]
    groups = {}
    for r in rows:
        groups.setdefault(_key(r), []).append(r)
    per = []
    for (path, run, point), g in sorted(groups.items(), key=_order(meta)):
        cost = np.array([r["cost_sum"] for r in g])
        comp = sum(1 for r in g if r["completed"])
        p, lo, hi = wilson(comp, len(g))
        entry = {"path": path, "run": run, "point": point, "controller": g[0]["controller"], "n": len(g),
                 "lambda": g[0]["lambda"], "noise_sigma": g[0]["noise_sigma"], "nu": g[0]["nu"],
                 "samples": g[0]["samples"], "completion_rate": p, "completion_ci95": [lo, hi],
                 "cost": dict(_pct(cost), mean=float(cost.mean())),
                 "max_cross_track_error": _pct([r["max_cross_track_error"] for r in g]),
                 "mean_cross_track_error": _pct([r["mean_cross_track_error"] for r in g]),
                 "detectors": detector_counts(g)}
        per.append(entry)
    comparisons = []
    base = meta.get("baseline")
    if base is not None:
        bcost = {(r["variation"], r.get("path", "")): r["cost_sum"] for r in rows if r["run"] == base}
        for (path, run, point), g in sorted(groups.items(), key=_order(meta)):
            if run == base:
                continue
            pairs = [(r["cost_sum"], bcost[(r["variation"], path)]) for r in g if (r["variation"], path) in bcost]
            if not pairs:
                continue
            a = np.array(pairs)
            wins = float(np.sum(a[:, 0] < a[:, 1]) + 0.5 * np.sum(a[:, 0] == a[:, 1]))
            p, lo, hi = wilson(wins, len(a))
            ratio = a[:, 0] / np.where(a[:, 1] > 0, a[:, 1], np.nan)
            ratio = ratio[np.isfinite(ratio)]
            med, mlo, mhi = median_ci(ratio)
            comparisons.append({"path": path, "run": run, "point": point, "baseline": base, "n": len(a), "win_rate": p,
                                "win_rate_ci95": [lo, hi], "cost_ratio_median": med,
                                "cost_ratio_median_ci95": [mlo, mhi], "cost_ratio": _pct(ratio)})
    sweeps = []
    for key, vals in (meta.get("sweep") or {}).items():
        for path in meta.get("paths") or [""]:
            for run in runs:
                pts = [e for e in per if e["run"] == run and e["path"] == path and e["controller"] == "mppi"]
                if len(pts) < 2:
                    continue
                curve = [{"value": e[key], "median_cost": e["cost"]["p50"], "p25": e["cost"]["p25"],
                          "p75": e["cost"]["p75"], "completion_rate": e["completion_rate"]} for e in pts]
                best = min(curve, key=lambda c: (c["median_cost"] if c["median_cost"] is not None else math.inf))
                sweeps.append({"parameter": key, "path": path, "run": run, "curve": curve,
                               "recommended": best["value"]})
    return {"campaign": meta["campaign"], "digest": meta["digest"], "scenario": meta["scenario"],
            "preset": meta["preset"], "variations": meta["flights"], "n_flights": len(rows),
            "device": meta.get("device"), "wall_time_s": meta.get("wall_time_s"), "runs": per,
            "comparisons": comparisons, "sweeps": sweeps, "worst_flights": worst_flights(rows, meta)}


def fired_detectors(r) -> list:
    """The detectors a row fired, by name (``not_completed`` first)."""
    out = [] if r["completed"] else ["not_completed"]
    if r.get("acquired") is False:
        out.append("never_acquired")
    if (r.get("loops") or 0) > 0:
        out.append(f"loops={r['loops']}")
    out += [k for k in ("stalled", "turned_around", "excursion_exceeded") if r.get(k)]
    return out


def detector_counts(g) -> dict:
    """Counts of the flights of ``g`` each detector fired on, and percentiles of the continuous ones."""
    n = lambda f: int(sum(1 for r in g if f(r)))  # noqa: E731
    return {"n": len(g), "not_completed": n(lambda r: not r["completed"]), "loops": n(lambda r: (r.get("loops") or 0) > 0),
            "extra_turns": int(sum(r.get("loops") or 0 for r in g)), "stalled": n(lambda r: r.get("stalled")),
            "turned_around": n(lambda r: r.get("turned_around")),
            "excursion_exceeded": n(lambda r: r.get("excursion_exceeded")),
            "never_acquired": n(lambda r: r.get("acquired") is False), "any": n(lambda r: bool(fired_detectors(r))),
            "time_over_ideal": _pct([np.nan if r.get("time_over_ideal") is None else r["time_over_ideal"] for r in g]),
            "max_excursion": _pct([np.nan if r.get("max_excursion") is None else r["max_excursion"] for r in g]),
            "max_tracking_error": _pct([np.nan if r.get("max_tracking_error") is None else r["max_tracking_error"]
                                        for r in g])}


def _badness(r):
    toi = r.get("time_over_ideal")
    return (not r["completed"], r.get("loops") or 0, bool(r.get("turned_around")), bool(r.get("stalled")),
            bool(r.get("excursion_exceeded")), math.inf if toi is None else toi, r.get("max_excursion") or 0.0,
            -r["flight"])


def worst_flights(rows, meta: dict, n: int = N_WORST) -> list:
    """The ``n`` worst flights of each run (not completed, then more extra turns, turned around,
    stalled, over the excursion limit, then the time over ideal and the excursion), each with what fired and the
    command that flies it again alone."""
    out = []
    for run in meta["runs"]:
        g = sorted((r for r in rows if r["run"] == run), key=_badness, reverse=True)[:n]
        for r in g:
            out.append({"run": run, "flight": r["flight"], "variation": r["variation"], "family": r.get("family"),
                        "fired": fired_detectors(r), "completed": r["completed"], "time_over_ideal": r.get("time_over_ideal"),
                        "max_excursion": r.get("max_excursion"), "cost_sum": r["cost_sum"],
                        "command": replay_command(meta, r["flight"])})
    return out


def by_bins(rows, run: str, xkey: str, ykey: str, bins):
    """Percentiles (5, 50, 95) of ``ykey`` per bin of ``xkey`` for one run (sweep point 0, all paths):
    ``(centres, p5, p50, p95, n)``."""
    x = np.array([np.nan if r[xkey] is None else r[xkey] for r in rows if r["run"] == run and r["point"] == 0])
    y = np.array([r[ykey] for r in rows if r["run"] == run and r["point"] == 0])
    out = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = (x >= lo) & (x < hi)
        if m.sum() >= 3:
            out.append((0.5 * (lo + hi), *np.percentile(y[m], [5, 50, 95]), int(m.sum())))
    return out


def win_rate_bins(rows, run: str, point: int, baseline: str, xkey: str, bins):
    """Win rate of ``run`` (sweep point ``point``) against ``baseline`` per bin of ``xkey`` (a
    variation's value): ``[(centre, p, lo95, hi95, n), ...]`` for bins with at least 3 variations."""
    base = {(r["variation"], r.get("path", "")): r["cost_sum"] for r in rows if r["run"] == baseline}
    pairs = [(r[xkey], r["cost_sum"], base[(r["variation"], r.get("path", ""))]) for r in rows
             if r["run"] == run and r["point"] == point and (r["variation"], r.get("path", "")) in base
             and r[xkey] is not None]
    out = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = [(a, b) for x, a, b in pairs if lo <= x < hi]
        if len(sel) >= 3:
            wins = sum(1.0 if a < b else 0.5 if a == b else 0.0 for a, b in sel)
            p, plo, phi = wilson(wins, len(sel))
            out.append((0.5 * (lo + hi), p, plo, phi, len(sel)))
    return out


__all__ = ["win_rate_bins", "write_csv", "read_csv", "write_part", "read_part", "check_meta", "check_part",
           "merge_parts", "wilson", "median_ci", "aggregate",
           "by_bins", "FLIGHT_METRICS", "LABELS"]
