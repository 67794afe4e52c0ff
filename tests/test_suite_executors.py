"""The suite on its executors: the same rows from a local process pool and from a local Ray instance, rows on
disk as they finish, a resumed suite that runs only what is missing, failures kept apart and retried."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim.experiments.executors import LocalExecutor, ray_available
from sim.experiments.run_store import RUNS, RunStore, StoreMismatch, header_diff
from sim.experiments.suite import run_suite

# short scenarios (2 s simulated, the move starts at 0.4 s) keep each run to a few seconds
KW = {"methods": ["md"], "policies": ["CF-VST"], "grid": 24, "duration_s": 2.0}


def _rows_on_disk(out: Path) -> list[dict]:
    lines = (out / RUNS).read_text().splitlines()
    return [json.loads(x) for x in lines[1:]]


@pytest.mark.skipif(not ray_available(), reason="Ray is not installed: pip install 'softarm[cluster]' "
                                                "(.ci/run installs it, so CI runs this test)")
def test_local_pool_and_local_ray_give_identical_rows(tmp_path: Path) -> None:
    from sim.experiments.executors import RayExecutor

    pool = LocalExecutor(2)
    try:
        a = run_suite(tmp_path / "local", 3, first_seed=21, executor=pool, **KW)  # type: ignore[arg-type]
    finally:
        pool.close()
    ray_ex = RayExecutor(num_cpus=2)
    try:
        import ray

        assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}  # loopback only
        b = run_suite(tmp_path / "ray", 3, first_seed=21, executor=ray_ex, **KW)  # type: ignore[arg-type]
    finally:
        ray_ex.close()
    assert (a["executor"], b["executor"]) == ("local", "ray")
    assert len(a["runs"]) == len(b["runs"]) == 3 and not a["failed"] and not b["failed"]
    for ra, rb in zip(a["runs"], b["runs"], strict=True):
        assert ra == rb, f"seed {ra['seed']}: local and Ray rows differ"
    assert a["summary"] == b["summary"]
    # both wrote every row to runs.jsonl as it finished (completion order), the same set
    key = lambda r: (r["seed"], r["method"], r["policy"])  # noqa: E731
    assert sorted(_rows_on_disk(tmp_path / "local"), key=key) == sorted(_rows_on_disk(tmp_path / "ray"), key=key)


def test_suite_resumes_from_its_rows_and_retries_failures(tmp_path: Path) -> None:
    out = tmp_path / "s"
    first = run_suite(out, 1, first_seed=5, workers=1, **KW)  # type: ignore[arg-type]
    assert first["resumed_runs"] == 0 and len(first["runs"]) == 1
    # interrupted mid-write: half a row after the last newline is dropped, not read as a row
    with (out / RUNS).open("a") as f:
        f.write('{"seed": 6, "method": "md", "pol')
    second = run_suite(out, 2, first_seed=5, workers=1, **KW)  # type: ignore[arg-type]
    assert second["resumed_runs"] == 1 and [r["seed"] for r in second["runs"]] == [5, 6]
    assert second["runs"][0] == first["runs"][0]
    assert len(_rows_on_disk(out)) == 2  # the cut line is gone, seed 6 appended once
    third = run_suite(out, 2, first_seed=5, workers=1, **KW)  # type: ignore[arg-type]
    assert third["resumed_runs"] == 2 and third["runs"] == second["runs"]

    # other settings into the same directory: refused, not mixed
    with pytest.raises(StoreMismatch, match="other settings") as refused:
        run_suite(out, 2, first_seed=5, workers=1, **{**KW, "duration_s": 2.5})  # type: ignore[arg-type]
    assert "duration_s" in str(refused.value) and "2.5" in str(refused.value)  # it says what differs

    # a run that raises is a failed row (with its error), the suite goes on and says so
    bad = tmp_path / "bad"
    doc = run_suite(bad, 1, first_seed=5, workers=1, params={"cforce.ks": -1.0}, **KW)  # type: ignore[arg-type]
    assert doc["runs"] == [] and len(doc["failed"]) == 1 and "cforce.ks" in doc["failed"][0]["error"]
    assert "cforce.ks" in (bad / "failures.jsonl").read_text()
    assert "1 run(s) failed" in (bad / "summary.md").read_text()


def test_run_store_refuses_foreign_files(tmp_path: Path) -> None:
    (tmp_path / RUNS).write_text('{"seed": 1}\n')
    with pytest.raises(StoreMismatch, match="header"):
        RunStore(tmp_path, {"a": 1})
    store = RunStore(tmp_path, {"a": 1}, fresh=True)
    store.add({"seed": 1, "method": "md", "policy": "MAX", "x": (1.5, 2)})
    store.close()
    again = RunStore(tmp_path, {"a": 1})
    assert again.select([(1, "md", "MAX")]) == [{"seed": 1, "method": "md", "policy": "MAX", "x": [1.5, 2]}]
    again.close()


def test_config_keys_the_suite_sets_itself_are_named() -> None:
    from controller.config import Config, with_keys
    from sim.experiments.suite import ignored_config_keys

    assert ignored_config_keys(Config()) == []
    cfg = with_keys(Config(), {"cforce.ks": 0.3, "control.cforce_damping": 2.0, "cforce.radius_rad": 0.4})
    assert ignored_config_keys(cfg) == ["cforce.ks", "control.cforce_damping"]  # radius: the suite keeps it


def test_header_diff_names_the_nested_keys_that_changed() -> None:
    stored = {"config": {"perception": {"grid": 24}, "safety": {"detect": True}}, "seeds": 10}
    now = {"config": {"perception": {"grid": 24, "nice": -5}, "safety": {"detect": False}}, "seeds": 10}
    assert header_diff(stored, now) == ["config.perception.nice: absent → -5", "config.safety.detect: true → false"]
    assert header_diff(now, now) == []
