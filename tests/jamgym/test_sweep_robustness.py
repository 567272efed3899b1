"""Sweep robustness: NaN and mixed-type measurements, malformed cache files, and the
defaults a parameter override re-derives (``sleeve=false``)."""

from __future__ import annotations

import json
import math

import pytest

from jamgym import SegmentConfig
from jamgym import sweep as sw
from jamgym.sweep import Cache, grid, make_tasks, read_table, run_sweep

ODD = "sweep_helpers:odd"
FAKE = "sweep_helpers:fake"


def test_nan_is_cached_as_a_number_and_tables_take_mixed_types(tmp_path):
    pts = grid([("friction", (0.1, 0.2, 0.3))])
    kw = {"nan_at": 0.2, "text_at": 0.3}
    out = tmp_path / "sweep"
    res = run_sweep(pts, (0,), measure=ODD, measure_kw=kw, out=out, backend="serial",
                    progress=False)
    assert res.failed == 0 and res.computed == 3
    entry = json.loads(Cache(out / "cache").path(res.rows[1]["key"]).read_text())
    assert isinstance(entry["outcome"]["result"]["value"], float)
    assert math.isnan(entry["outcome"]["result"]["value"])
    table = read_table(out / "results.csv")
    assert table[0]["value"] == 0.1 and math.isnan(table[1]["value"])
    assert table[2]["value"] == "n/a"
    again = run_sweep(pts, (0,), measure=ODD, measure_kw=kw, out=out, backend="serial",
                      progress=False)
    assert again.cached == 3 and math.isnan(again.rows[1]["value"])
    pq = pytest.importorskip("pyarrow.parquet")
    t = pq.read_table(out / "results.parquet")
    assert t.num_rows == 3 and t.column("value").to_pylist() == ["0.1", "nan", "n/a"]
    assert t.column("seed").to_pylist() == [0, 0, 0]  # the other columns keep their types


def test_nan_only_column_writes_parquet_as_numbers(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    pts = grid([("friction", (0.1, 0.2))])
    run_sweep(pts, (0,), measure=ODD, measure_kw={"nan_at": 0.2}, out=tmp_path,
              backend="serial", progress=False)
    values = pq.read_table(tmp_path / "results.parquet").column("value").to_pylist()
    assert values[0] == 0.1 and math.isnan(values[1])


def test_nan_text_of_older_cache_entries_reads_as_nan(tmp_path):
    cache = Cache(tmp_path)
    cache.path("k").write_text(json.dumps({"outcome": {"status": "ok", "result": {
        "value": "nan", "other": "inf", "label": "x"}}}))
    res = cache.get("k")["outcome"]["result"]
    assert math.isnan(res["value"]) and res["other"] == math.inf and res["label"] == "x"


@pytest.mark.parametrize("text", [
    "{}", "[]", "null", "3", '"ok"', '{"outcome": "ok"}', '{"outcome": null}',
    '{"outcome": {"status": "ok"}}', '{"outcome": {"status": "ok", "result": {}}}',
    '{"outcome": {"status": "ok", "result": [1, 2]}}',
    '{"outcome": {"status": "done", "result": {"value": 1.0}}}',
    '{"outcome": {"status": "failed"}}', "[[[[", "\xff\xfe",
])
def test_malformed_cache_entries_are_recomputed(tmp_path, text):
    log = tmp_path / "calls.txt"
    kw = {"log": str(log)}
    pts = grid([("friction", (0.1, 0.2))])
    out = tmp_path / "sweep"
    first = run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="serial",
                      progress=False)
    path = Cache(out / "cache").path(first.rows[0]["key"])
    path.write_bytes(text.encode("latin-1"))
    res = run_sweep(pts, (0,), measure=FAKE, measure_kw=kw, out=out, backend="serial",
                    progress=False)
    assert (res.computed, res.cached, res.failed) == (1, 1, 0)
    assert [r["value"] for r in res.rows] == pytest.approx([2.0, 3.0])
    assert len(log.read_text().splitlines()) == 3
    assert json.loads(path.read_text())["outcome"]["status"] == "ok"  # rewritten


def test_builtin_measure_entry_without_its_quantity_is_recomputed(tmp_path, monkeypatch):
    calls = []

    def fake_stiffness(config, vacuum, seed, **kw):
        calls.append(seed)
        return {"stiffness": 5.0, "converged": True}, {}

    monkeypatch.setitem(sw._BUILTIN, "stiffness", fake_stiffness)
    (task,) = make_tasks([{"vacuum": 0.0}], (0,))
    cache = Cache(tmp_path / "cache")
    cache.put(task.key, {"outcome": {"status": "ok", "result": {"converged": True}}})
    res = run_sweep([{"vacuum": 0.0}], (0,), out=tmp_path, backend="serial", progress=False)
    assert calls == [0] and res.computed == 1 and res.rows[0]["stiffness"] == 5.0


@pytest.mark.parametrize("dim", [2, 3])
def test_sleeve_false_override_takes_the_bare_defaults(dim):
    base = SegmentConfig(dim=dim)
    assert base.dt_safety == 0.35 and base.mass_scaling == (25.0 if dim == 3 else 1.0)
    bare = SegmentConfig(dim=dim, sleeve=False)
    assert (bare.dt_safety, bare.mass_scaling) == (0.9, 1.0)
    assert base.with_(sleeve=False) == bare
    (task,) = make_tasks([{"sleeve": False}], (0,), base=base)
    assert task.config == sw._canon(bare.to_dict())
    # ... and back: the sleeve's defaults again; explicit values are kept
    assert base.with_(sleeve=False).with_(sleeve=True) == base
    assert SegmentConfig(dim=dim, dt_safety=0.5).with_(sleeve=False).dt_safety == 0.5
    ms = SegmentConfig(dim=dim, mass_scaling=4.0).with_(sleeve=False)
    assert ms.mass_scaling == 4.0 and ms.dt_safety == 0.9


def test_defaults_re_derive_after_several_copies():
    # a copy of a copy still knows which fields took a default
    a = SegmentConfig().with_(friction=0.3).with_(dim=3)
    assert a == SegmentConfig(dim=3, friction=0.3)
    assert SegmentConfig(dim=3).with_(friction=0.3).with_(sleeve=False) == \
        SegmentConfig(dim=3, friction=0.3, sleeve=False)
