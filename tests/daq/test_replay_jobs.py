"""Many logs replayed at once (``replay A B ... --jobs N`` / ``--dask``): one table across them."""

from __future__ import annotations

from pathlib import Path

import pytest

from continuum_wrench.cli import main
from continuum_wrench.daq.replay import ReplayOptions
from continuum_wrench.daq.replay_jobs import replay_many
from continuum_wrench.errors import InputError
from continuum_wrench.logging import open_recording


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("logs")
    out = []
    moves = (["--psi-deg", "20,0,15,90,10,180", "--move-duration", "0.9"], [])
    for k, move in enumerate(moves):
        p = d / f"log{k}.mcap"
        args = ["run", "--backend", "sim://?clock=virtual", "--duration", "1.2", *move]
        code = main([*args, "--record", str(p)])
        assert code == 0
        out.append(p)
    return out


def _samples(path: Path) -> int:
    with open_recording(path) as r:
        return r.counts["/wrench/estimate"]


def test_two_jobs_give_one_row_per_log_all_bit_exact(logs: list[Path], tmp_path: Path) -> None:
    res = replay_many(logs, ReplayOptions(input_path=logs[0]), jobs=2, out_dir=tmp_path / "re")
    assert res["engine"] == "processes" and res["workers"] == 2 and res["failed"] == 0
    assert [r["input"] for r in res["logs"]] == [str(p) for p in logs]
    for row, p in zip(res["logs"], logs, strict=True):
        n = _samples(p)
        assert row["samples"] == row["compared"] == row["bit_exact"] == n > 300
        assert Path(row["out"]).is_file() and _samples(Path(row["out"])) == n
        # the simulator's truth is recorded: the replayed estimate's error against it
        truth = row["truth"]
        assert truth["n"] == n and set(truth["force_err_g"]) == {"mean", "std", "p95", "max"}
        assert 0 <= truth["moment_err_mNm"]["p95"] <= truth["moment_err_mNm"]["max"]
        assert len(truth["force_err_g"]["mean"]) == len(truth["force_err_g"]["std"]) == 3
    assert res["samples"] == sum(_samples(p) for p in logs)
    assert res["elapsed_s"] > 0


def test_a_bad_log_is_its_own_row_and_the_others_still_run(
    logs: list[Path], tmp_path: Path
) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    res = replay_many([logs[0], bad], ReplayOptions(input_path=bad), jobs=2)
    assert res["failed"] == 1
    good, broken = res["logs"]
    assert good["error"] is None and good["bit_exact"] == _samples(logs[0])
    assert "LogFormatError" in broken["error"] and str(bad) in broken["input"]


def test_bad_arguments_are_refused_by_name(logs: list[Path], tmp_path: Path) -> None:
    with pytest.raises(InputError, match="--jobs"):
        replay_many(logs, ReplayOptions(input_path=logs[0]), jobs=0)
    with pytest.raises(InputError, match="no such recording"):
        replay_many([tmp_path / "nope.mcap"], ReplayOptions(input_path=logs[0]))
    with pytest.raises(InputError, match="--view"):
        replay_many(logs, ReplayOptions(input_path=logs[0], view=True))
    clash = tmp_path / "a"
    clash.mkdir()
    (clash / logs[0].name).write_bytes(logs[0].read_bytes())
    with pytest.raises(InputError, match="same file name"):
        replay_many(
            [logs[0], clash / logs[0].name],
            ReplayOptions(input_path=logs[0]),
            out_dir=tmp_path / "o",
        )


@pytest.mark.slow
def test_the_same_job_on_a_dask_local_cluster(logs: list[Path]) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    ) as cluster:
        res = replay_many(
            logs, ReplayOptions(input_path=logs[0]), dask_address=cluster.scheduler_address
        )
    assert res["engine"] == "dask" and res["workers"] == 2 and res["failed"] == 0
    for row, p in zip(res["logs"], logs, strict=True):
        assert row["bit_exact"] == row["samples"] == _samples(p)


def test_the_command_prints_one_table_and_exits_1_naming_a_failed_log(
    logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    assert main(["replay", *map(str, logs), "--jobs", "2", "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["failed"] == 0 and out["workers"] == 2 and out["elapsed_s"] > 0
    assert [r["bit_exact"] for r in out["logs"]] == [_samples(p) for p in logs]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n broken")
    assert main(["replay", str(logs[0]), str(bad), "--quiet"]) == 1
    cap = capsys.readouterr()
    assert "2001" not in cap.err and cap.err.count("\n") == 1
    assert f"1 of 2 logs failed; first: {bad}" in cap.err
    assert str(logs[0]) in cap.out and "force error p95" in cap.out


def test_one_log_on_the_cluster_path_keeps_out_a_file(logs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "re.mcap"
    res = replay_many(logs[:1], ReplayOptions(input_path=logs[0]), jobs=2, out_dir=out)
    assert res["failed"] == 0 and out.is_file() and _samples(out) == _samples(logs[0])
