"""Campaign shards and their merge (``mppi_guidance_campaign --shard`` / ``merge``), against bad input.

``--shard i/n`` takes ASCII digits only and ``n`` no larger than the campaign's variations; a part
whose ``part.json`` or ``flights.csv`` was edited is refused field by field (exit 2, one line,
nothing written); a merge never writes into one of its inputs.
"""

from __future__ import annotations

import json
import os
import shutil
import time

import pytest
import yaml

from mppi_guidance_ros import campaign_cli
from mppi_guidance_ros.core.campaign.planner import COLUMNS
from mppi_guidance_ros.core.campaign import parse_shard, report
from mppi_guidance_ros.core.validation import ConfigError

# pursuit only, a fraction of a second per flight: the parts cost ~0.1 s each
TINY = {"scenario": "line_pursuit", "preset": "fast", "flights": 4, "duration": 0.3, "runs": ["pursuit"]}


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    """Two shard parts of a 4-variation campaign (written by the CLI) and the campaign file."""
    d = tmp_path_factory.mktemp("merge")
    f = d / "tiny.yaml"
    f.write_text(yaml.safe_dump(TINY))
    for i in range(2):
        rc = campaign_cli.main(["--campaign-file", str(f), "--device", "cpu", "--shard", f"{i}/2",
                                "--output", str(d / f"p{i}"), "--quiet"])
        assert rc == 0
    return d


@pytest.fixture
def work(parts, tmp_path):
    """Fresh copies of the two parts, free to tamper with."""
    for i in range(2):
        shutil.copytree(parts / f"p{i}", tmp_path / f"p{i}")
    return tmp_path


def _cli(args):
    """The exit status of the CLI (argparse's own refusals raise SystemExit)."""
    try:
        return campaign_cli.main(args)
    except SystemExit as exc:
        return exc.code


def _merge(work, capsys, *extra):
    rc = _cli(["merge", str(work / "p0"), str(work / "p1"), "--output", str(work / "m"), "--no-figures", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line_exit_2(rc, err, *words):
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith("mppi_guidance_campaign: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def test_the_untampered_parts_merge(work, capsys):
    rc, out, err = _merge(work, capsys)
    assert rc == 0, err
    rows = report.read_csv(str(work / "m" / "flights.csv"))
    assert [r["variation"] for r in rows] == [0, 1, 2, 3]
    assert json.loads((work / "m" / "part.json").read_text())["shard"] == [0, 1]


def _edit_meta(work, change):
    p = work / "p1" / "part.json"
    meta = json.loads(p.read_text())
    p.write_text(json.dumps(change(meta)))


@pytest.mark.parametrize("change, words", [
    (lambda m: {}, ["part.json", "campaign: missing"]),
    (lambda m: [], ["part.json", "expected a JSON object, got a list"]),
    (lambda m: "x", ["part.json", "expected a JSON object, got a string"]),
    (lambda m: dict(m, shard=[1, 2.5]), ["part.json", "shard:", "[1, 2.5]"]),
    (lambda m: dict(m, shard=[1, True]), ["part.json", "shard:"]),
    (lambda m: dict(m, shard=[1]), ["part.json", "shard:"]),
    (lambda m: dict(m, shard="1/2"), ["part.json", "shard:"]),
    (lambda m: dict(m, shard=[0, 1000000000]), ["part.json", "shard:", "<= flights (4)"]),
    (lambda m: dict(m, flights="4"), ["part.json", "flights:"]),
    (lambda m: dict(m, flights=10 ** 30), ["part.json", "flights:"]),
    (lambda m: dict(m, variations=[1, 2]), ["part.json", "variations:"]),
    (lambda m: dict(m, variations=[True, 3]), ["part.json", "variations:"]),
    (lambda m: dict(m, runs="pursuit"), ["part.json", "runs:"]),
    (lambda m: dict(m, runs=[]), ["part.json", "runs:"]),
    (lambda m: dict(m, baseline="mppi"), ["part.json", "baseline:"]),
    (lambda m: dict(m, sweep=[]), ["part.json", "sweep:"]),
    (lambda m: dict(m, sweep={"lambda": ["x"]}), ["part.json", "sweep.lambda"]),
    (lambda m: dict(m, wall_time_s="fast"), ["part.json", "wall_time_s:"]),
    (lambda m: dict(m, wall_time_s=float("nan")), ["part.json", "wall_time_s:"]),
    (lambda m: dict(m, n_flights=7), ["part.json", "n_flights:", "2 rows"]),
    (lambda m: dict(m, digest=5), ["part.json", "digest:"]),
    (lambda m: dict(m, paths=[1]), ["part.json", "paths:"]),
], ids=["empty-object", "a-list", "a-string", "shard-float", "shard-bool", "shard-short", "shard-text", "shard-huge",
        "flights-text", "flights-huge", "variations-other", "variations-bool", "runs-text", "runs-empty",
        "baseline-unknown", "sweep-list", "sweep-text", "wall-time-text", "wall-time-nan", "n-flights", "digest-number",
        "paths-number"])
def test_a_tampered_part_json_is_refused_with_one_line(work, capsys, change, words):
    _edit_meta(work, change)
    t0 = time.perf_counter()
    rc, out, err = _merge(work, capsys)
    assert time.perf_counter() - t0 < 5.0  # refused, not computed
    _one_line_exit_2(rc, err, *words)
    assert not (work / "m").exists() and out == ""


def test_a_part_of_the_same_digest_with_other_runs_is_refused(work, capsys):
    _edit_meta(work, lambda m: dict(m, runs=["pursuit", "mppi"]))
    rc, _, err = _merge(work, capsys)
    _one_line_exit_2(rc, err, "merge:", "runs")


def test_json_that_is_not_json_is_refused(work, capsys):
    (work / "p0" / "part.json").write_text('{"shard": [0, 2]')
    rc, _, err = _merge(work, capsys)
    _one_line_exit_2(rc, err, "part.json", "not valid JSON")


def _edit_csv(work, edit):
    p = work / "p0" / "flights.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(edit(lines)) + "\n")


def _cell(line, column, value):
    cells = line.split(",")
    cells[COLUMNS.index(column)] = value
    return ",".join(cells)


@pytest.mark.parametrize("edit, words", [
    (lambda ls: [ls[0], _cell(ls[1], "flight", "x")] + ls[2:], ["flights.csv", "line 2", "flight:", "'x'"]),
    (lambda ls: [ls[0], _cell(ls[1], "flight", "1_0")] + ls[2:], ["flights.csv", "line 2", "flight:", "'1_0'"]),
    (lambda ls: [ls[0], _cell(ls[1], "variation", "\u0663")] + ls[2:], ["flights.csv", "line 2", "variation:"]),
    (lambda ls: [ls[0], _cell(ls[1], "cost_sum", "cheap")] + ls[2:], ["flights.csv", "line 2", "cost_sum:"]),
    (lambda ls: [ls[0], _cell(ls[1], "cost_sum", "")] + ls[2:], ["flights.csv", "line 2", "cost_sum:", "empty"]),
    (lambda ls: [ls[0], _cell(ls[1], "completed", "yes")] + ls[2:], ["flights.csv", "line 2", "completed:"]),
    (lambda ls: [ls[0], ls[1][:20]] + ls[2:], ["flights.csv", "line 2", f"{len(COLUMNS)} columns"]),
    (lambda ls: [ls[0], ls[1] + ",9"] + ls[2:], ["flights.csv", "line 2", f"{len(COLUMNS)} columns"]),
    (lambda ls: [ls[0], _cell(ls[1], "variation", "1")] + ls[2:], ["flights.csv", "line 2", "variation:",
                                                                      "not one of the part's"]),
    (lambda ls: [ls[0], _cell(ls[1], "run", "mppi")] + ls[2:], ["flights.csv", "line 2", "run:"]),
    (lambda ls: [ls[0], ls[1], ls[1]] + ls[2:], ["flights.csv", "flight 0", "more than once"]),
], ids=["flight-text", "flight-underscore", "variation-arabic-digit", "cost-text", "cost-empty", "completed-yes",
        "short-row", "long-row", "variation-of-another-shard", "unknown-run", "repeated-flight"])
def test_a_tampered_flights_csv_is_refused_with_one_line(work, capsys, edit, words):
    _edit_csv(work, edit)
    rc, out, err = _merge(work, capsys)
    _one_line_exit_2(rc, err, *words)
    assert not (work / "m").exists()


@pytest.mark.parametrize("output", ["p0", "p1", "p0/", "p0/../p0"])
def test_a_merge_refuses_to_write_into_one_of_its_parts(work, capsys, output):
    before = {p: (work / p / "part.json").read_bytes() for p in ("p0", "p1")}
    rc = campaign_cli.main(["merge", str(work / "p0"), str(work / "p1"), "--output", str(work) + "/" + output,
                            "--no-figures"])
    _one_line_exit_2(rc, capsys.readouterr().err, "--output", "one of the parts")
    assert {p: (work / p / "part.json").read_bytes() for p in ("p0", "p1")} == before
    assert _merge(work, capsys)[0] == 0  # the parts still merge


def test_a_merge_refuses_an_output_that_is_a_symlink_to_a_part(work, capsys):
    os.symlink(work / "p1", work / "link")
    rc = campaign_cli.main(["merge", str(work / "p0"), str(work / "p1"), "--output", str(work / "link"),
                            "--no-figures"])
    _one_line_exit_2(rc, capsys.readouterr().err, "--output", "one of the parts")


# --------------------------------------------------------------------------- --shard
@pytest.mark.parametrize("text", ["0/99999999999999999999", "0/5", "1_0/20", "0/2_0", "\u0661/4", "0/\u0664",
                                  "\uff10/2", "+1/2", " 0/2", "0/2 ", "5/4", "0/0", "-1/3", "1/2/3", "", "/", "a/b"])
def test_cli_shard_out_of_form_or_beyond_the_variations_is_one_line(text, parts, tmp_path, capsys):
    rc = _cli(["--campaign-file", str(parts / "tiny.yaml"), "--device", "cpu", f"--shard={text}",
               "--output", str(tmp_path / "o"), "--quiet"])
    _one_line_exit_2(rc, capsys.readouterr().err, "shard:")
    assert not (tmp_path / "o").exists()


def test_parse_shard_takes_ascii_integers_and_bounds_n_by_the_variations():
    assert parse_shard("3/4") == (3, 4) and parse_shard((0, 1)) == (0, 1)
    assert parse_shard("3/4", flights=4) == (3, 4)
    with pytest.raises(ConfigError, match=r"shard: .*<= flights \(4\).*'0/5'"):
        parse_shard("0/5", flights=4)
    with pytest.raises(ConfigError, match="shard: "):
        parse_shard("0/99999999999999999999")  # above any campaign's variations
    for bad in ("1_0/20", "\u0661/4", (0, 2.5), (True, 2), ("0", 2)):
        with pytest.raises(ConfigError, match="shard: "):
            parse_shard(bad)


def test_shard_n_up_to_the_variations_still_flies(parts, tmp_path, capsys):
    rc = campaign_cli.main(["--campaign-file", str(parts / "tiny.yaml"), "--device", "cpu", "--shard", "3/4",
                            "--output", str(tmp_path / "o"), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert [r["variation"] for r in report.read_csv(str(tmp_path / "o" / "flights.csv"))] == [3]
