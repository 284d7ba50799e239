"""``lbl fov-opt`` and its engine: real localisation runs on short synthetic drives, serial vs
Dask, checkpoint and resume, outputs and errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from cli.fovopt_engine import (
    TIMING_FIELDS,
    Checkpoint,
    DriveInput,
    Experiment,
    RunContext,
    Task,
    checkpoint_path,
    dask_client,
    execute_task,
    run_experiment,
    run_header,
    run_tasks,
)
from cli.main import lbl
from formats.drive import write_drive
from formats.maps import write_map
from formats.vehicle_config import load_vehicle_config, vehicle_config_to_xml, write_vehicle_config
from lbl.config import VehicleConfig
from lbl.errors import ConfigError
from lbl.fovopt import (
    RunScore,
    TrapezoidGeometry,
    front_camera_only,
    parse_grid,
    task_rng,
)
from lbl.noising import NoiseParams
from tests.lbl.localise_scenarios import DriveSpec, make_drive, make_world

GRID = "h=10:30:20,w=-4:0:4"  # 2 × 2 points
WEATHERS = ("dry", "dry", "wet", "wet")


@dataclasses.dataclass(frozen=True)
class Data:
    root: Path
    drives: list[Path]
    map: Path
    config: Path


def _test_config() -> VehicleConfig:
    """The test vehicle made cheap: a 10 Hz front camera, 100 particles, 5 Hz output."""
    from formats.vehicle_config import default_vehicle_config

    cfg = default_vehicle_config()
    sensors = tuple(
        dataclasses.replace(s, rate_hz=10.0, enabled=True) if s.name == "front_camera" else s
        for s in cfg.sensors
    )
    plm = dataclasses.replace(cfg.plm, f_min=100, f_max=100, rate_hz=5.0)
    return dataclasses.replace(cfg, sensors=sensors, plm=plm, name="cheap test vehicle")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Data:
    root = tmp_path_factory.mktemp("fovopt")
    cfg = _test_config()
    write_vehicle_config(cfg, root / "vehicle.xml")
    world = make_world(120.0, seed=3, curvy=False)
    write_map(world.ground_truth_map(), root / "map.gml")
    paths = []
    for i, w in enumerate(WEATHERS):
        spec = DriveSpec(duration_s=3.0, seed=20 + i, clutter_per_cycle=0.3 if w == "wet" else 0.05)
        d = make_drive(world, front_camera_only(cfg), spec).drive
        path = root / f"{w}-{i}.drive"
        write_drive(dataclasses.replace(d, drive_id=f"{w}-{i}", weather=w), path)
        paths.append(path)
    return Data(root, paths, root / "map.gml", root / "vehicle.xml")


def _args(data: Data, out: Path, *extra: str) -> list[str]:
    return [
        "fov-opt",
        *map(str, data.drives),
        "--map",
        str(data.map),
        "--config",
        str(data.config),
        "-o",
        str(out),
        "--grid",
        GRID,
        "--seed",
        "5",
        *extra,
    ]


EVAL_SEEDS = 2


def _experiment(data: Data, hold_out: int = 1) -> Experiment:
    """The experiment the command builds, made directly (for the engine tests)."""
    from formats.io import sha256_file
    from lbl.fovopt import split_hold_out

    cfg = dataclasses.replace(load_vehicle_config(data.config), seed=5)
    drives = tuple(
        DriveInput(i, str(p), p.stem, WEATHERS[i], sha256_file(p / "manifest.json"), NoiseParams())
        for i, p in enumerate(data.drives)
    )
    train, held = split_hold_out(list(WEATHERS), hold_out)
    ctx = RunContext(
        str(data.map), sha256_file(data.map), front_camera_only(cfg), "front_camera", 5, 10
    )
    fov = cfg.sensor("front_camera").fov_vrf
    return Experiment(
        drives,
        train,
        held,
        ctx,
        parse_grid(GRID),
        TrapezoidGeometry.from_fov(fov),
        fov.copy(),
        eval_seeds=EVAL_SEEDS,
    )


def _checkpoint(exp: Experiment, path: Path, *, restart: bool = False) -> Checkpoint:
    header = run_header(exp.ctx, vehicle_config_to_xml(exp.ctx.config), NoiseParams())
    return Checkpoint.open(path, header, restart=restart)


def _strip(records: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Records without their wall time (the only field that may differ between runs)."""
    return {k: {f: v for f, v in r.items() if f not in TIMING_FIELDS} for k, r in records.items()}


# --------------------------------------------------------------------------------------------
# The command, serial


@pytest.fixture(scope="module")
def serial_run(data: Data) -> tuple[Path, str]:
    out = data.root / "serial" / "result.json"
    out.parent.mkdir()
    res = CliRunner().invoke(
        lbl, _args(data, out, "--hold-out", "1", "--workers", "0", "--eval-seeds", str(EVAL_SEEDS))
    )
    assert res.exit_code == 0, res.output
    return out, res.output


def test_command_writes_result_configs_and_table(data: Data, serial_run: tuple[Path, str]) -> None:
    out, text = serial_run
    doc = json.loads(out.read_text())
    assert doc["format"] == "lbl.fovopt" and doc["seed"] == 5 and doc["grid"] == GRID
    assert [d["drive_id"] for d in doc["drives"]] == ["dry-0", "wet-2"]  # the training drives
    for d in doc["drives"]:
        assert len(d["points"]) == 4
        assert all(p["mu_m"] is not None and p["mu_m"] > 0 for p in d["points"])
        assert any(p["kept"] for p in d["points"])
    roles = {d["drive_id"]: d["role"] for d in doc["inputs"]["drives"]}
    assert roles == {"dry-0": "train", "dry-1": "held_out", "wet-2": "train", "wet-3": "held_out"}
    assert set(doc["categories"]) == {"dry", "wet"}
    assert doc["table"]["columns"] == ["dry", "wet", "standard"]
    assert doc["eval_seeds"] == EVAL_SEEDS
    assert len(doc["held_out"]) == 2 * EVAL_SEEDS * 3  # drives × seeds × FOVs
    assert sorted({r["repeat"] for r in doc["held_out"]}) == list(range(EVAL_SEEDS))
    assert doc["table"]["counts"] == [[1, 1, 1], [1, 1, 1]]  # a cell counts drives, not runs
    assert "mean error on held-out drives" in text and "standard" in text
    # one vehicle config per weather, valid against the XSD, with the optimised FOV
    for weather, cat in doc["categories"].items():
        path = Path(cat["config"])
        assert path == out.with_name(f"result-{weather}.xml")
        cfg = load_vehicle_config(path)
        cam = cfg.sensor("front_camera")
        assert cam.enabled
        np.testing.assert_allclose(cam.fov_vrf, cat["fov_vrf"], atol=1e-6)
        assert cfg.sensor("lidar").enabled  # the rest of the config is as given


def test_rerun_resumes_everything_from_the_checkpoint(
    data: Data, serial_run: tuple[Path, str]
) -> None:
    out, _ = serial_run
    before = json.loads(out.read_text())
    lines = checkpoint_path(out).read_text().splitlines()
    assert len(lines) == 1 + 2 * 4 + 2 * EVAL_SEEDS * 3  # header, grid runs, held-out runs
    res = CliRunner().invoke(
        lbl,
        _args(data, out, "--hold-out", "1", "--workers", "0", "--eval-seeds", "2", "--json"),
    )
    assert res.exit_code == 0, res.output
    assert checkpoint_path(out).read_text().splitlines() == lines  # nothing was run again
    after = json.loads(out.read_text())
    for key in ("drives", "categories", "held_out", "table"):
        assert after[key] == before[key]
    summary = json.loads(res.output[res.output.index("{") :])
    assert "points" not in summary["drives"][0]


def test_parquet_result(data: Data, serial_run: tuple[Path, str]) -> None:
    import pyarrow.parquet as pq

    out, _ = serial_run
    pq_out = out.with_name("result.parquet")
    # same run, other result file: reuse the JSON run's checkpoint
    checkpoint_path(pq_out).write_bytes(checkpoint_path(out).read_bytes())
    res = CliRunner().invoke(
        lbl, _args(data, pq_out, "--hold-out", "1", "--workers", "0", "--eval-seeds", "2")
    )
    assert res.exit_code == 0, res.output
    table = pq.read_table(pq_out)
    assert table.num_rows == 2 * 4 + 2 * EVAL_SEEDS * 3
    assert sorted(set(table.column("repeat").to_pylist())) == [0, 1]
    assert set(table.column("stage").to_pylist()) == {"grid", "eval"}
    meta = json.loads(table.schema.metadata[b"lbl.fovopt"])
    assert meta["table"]["columns"] == ["dry", "wet", "standard"]


# --------------------------------------------------------------------------------------------
# Serial vs Dask


def test_dask_run_gives_the_serial_results(data: Data, serial_run: tuple[Path, str]) -> None:
    out, _ = serial_run
    serial = {}
    for line in checkpoint_path(out).read_text().splitlines()[1:]:
        rec = json.loads(line)
        serial[rec["key"]] = rec
    exp = _experiment(data)
    ckpt = _checkpoint(exp, data.root / "dask.checkpoint.jsonl", restart=True)
    with dask_client(None, 2, processes=False) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        result, records = run_experiment(exp, ckpt, client=client)
    assert _strip(records) == _strip(serial)
    doc = json.loads(out.read_text())
    for c in result.categories:
        cat = doc["categories"][c.weather]
        assert (c.params.h_trap_m, c.params.w_m) == (cat["h_trap_m"], cat["w_m"])


def test_held_out_runs_of_a_drive_share_their_random_numbers(data: Data) -> None:
    """Common random numbers: the FOVs of the table meet the same random numbers per evaluation
    seed, so an FOV equal to the standard one scores exactly like it (a paired comparison); the
    seeds differ from each other; every grid point of a drive uses that drive's one stream."""
    from lbl.fovopt import CategoryFov

    exp = _experiment(data)
    same = CategoryFov(
        "dry", ("dry-0",), np.zeros((1, 2)), exp.standard, exp.standard_fov_vrf.copy()
    )
    tasks = [t for t in exp.eval_tasks([same]) if t.drive.index == 1]
    assert [(t.label, t.repeat) for t in tasks] == [
        ("dry", 0), ("standard", 0), ("dry", 1), ("standard", 1)
    ]  # fmt: skip
    assert tasks[0].stream == tasks[1].stream and tasks[0].key != tasks[1].key
    assert tasks[2].stream == tasks[3].stream != tasks[0].stream
    assert len({t.key for t in tasks}) == len(tasks)
    a, b = (execute_task(t, exp.ctx) for t in tasks[:2])
    assert a["mu_m"] == b["mu_m"] and a["bin_means_m"] == b["bin_means_m"]
    c = execute_task(tasks[2], exp.ctx)
    assert c["mu_m"] != a["mu_m"]  # another seed: other particle-filter draws
    grid = exp.grid_tasks()
    per_drive = {t.drive.index: t.stream for t in grid}
    assert all(t.stream == per_drive[t.drive.index] for t in grid)
    assert len(set(per_drive.values())) == len(exp.train) == 2


# --------------------------------------------------------------------------------------------
# Interruption and resume (counted task executions; a cheap deterministic task)


def _fake_task(task: Task, ctx: RunContext) -> dict[str, Any]:
    """A stand-in for a localisation run: μ from the task's own generator."""
    from cli.fovopt_engine import record_of

    rng = task_rng(ctx.seed, *task.stream)
    e = 0.3 + task.params.h_trap_m / 100.0 + rng.random(30) * 0.1
    return record_of(task, RunScore(float(e.mean()), 0.01, e.size), 0.0)


class SimulatedInterruptError(Exception):
    pass


class Counter:
    """A task function that logs every execution to a file (so that it also counts on Dask
    workers, which get a copy of the function), optionally failing after ``limit`` runs."""

    def __init__(self, log: Path, limit: int | None = None) -> None:
        self.log = log
        self.limit = limit
        log.write_text("")

    @property
    def calls(self) -> list[str]:
        return self.log.read_text().split()

    def __call__(self, task: Task, ctx: RunContext) -> dict[str, Any]:
        if self.limit is not None and len(self.calls) >= self.limit:
            raise SimulatedInterruptError(task.key)
        with self.log.open("a") as fh:
            fh.write(task.key + "\n")
        return _fake_task(task, ctx)


@pytest.mark.parametrize("use_dask", [False, True])
def test_interrupted_run_resumes_without_redoing_finished_points(
    data: Data, tmp_path: Path, use_dask: bool
) -> None:
    exp = _experiment(data, hold_out=0)
    tasks = exp.grid_tasks()
    assert len(tasks) == 4 * 4
    path = tmp_path / "run.checkpoint.jsonl"
    # an uninterrupted run for comparison
    full_fn = Counter(tmp_path / "full.log")
    full = run_tasks(tasks, exp.ctx, _checkpoint(exp, tmp_path / "full.jsonl"), task_fn=full_fn)
    assert len(full_fn.calls) == len(tasks)

    first = Counter(tmp_path / "first.log", limit=5)
    with pytest.raises(SimulatedInterruptError):
        run_tasks(tasks, exp.ctx, _checkpoint(exp, path), task_fn=first)
    first_calls = first.calls
    assert len(first_calls) == 5
    assert len(path.read_text().splitlines()) == 1 + 5
    # a kill while writing leaves half a line: it is dropped, that run is done again
    with path.open("a") as fh:
        fh.write('{"key": "grid/0/')
    second = Counter(tmp_path / "second.log")
    if use_dask:
        with dask_client(None, 2, processes=False) as client:
            done = run_tasks(tasks, exp.ctx, _checkpoint(exp, path), client=client, task_fn=second)
    else:
        done = run_tasks(tasks, exp.ctx, _checkpoint(exp, path), task_fn=second)
    second_calls = second.calls
    assert sorted(second_calls) == sorted(t.key for t in tasks if t.key not in first_calls)
    assert not set(second_calls) & set(first_calls)
    assert _strip(done) == _strip(full)
    assert len(path.read_text().splitlines()) == 1 + len(tasks)
    # and once more: nothing left to do
    third = Counter(tmp_path / "third.log")
    run_tasks(tasks, exp.ctx, _checkpoint(exp, path), task_fn=third)
    assert third.calls == []


def test_a_resumed_run_with_nothing_left_starts_no_cluster(data: Data, tmp_path: Path) -> None:
    from cli.fovopt_engine import LazyClient

    exp = _experiment(data, hold_out=0)
    tasks = exp.grid_tasks()
    path = tmp_path / "c.jsonl"
    run_tasks(tasks, exp.ctx, _checkpoint(exp, path), task_fn=Counter(tmp_path / "1.log"))
    with LazyClient("tcp://127.0.0.1:9", 1) as lazy:  # nothing listens there
        done = run_tasks(tasks, exp.ctx, _checkpoint(exp, path), client=lazy, task_fn=_fake_task)
    assert len(done) == len(tasks)


def test_a_changed_input_is_run_again(data: Data, tmp_path: Path) -> None:
    exp = _experiment(data, hold_out=0)
    tasks = exp.grid_tasks()
    path = tmp_path / "c.jsonl"
    run_tasks(tasks, exp.ctx, _checkpoint(exp, path), task_fn=Counter(tmp_path / "1.log"))
    changed = [
        dataclasses.replace(t, drive=dataclasses.replace(t.drive, fingerprint="x"))
        for t in tasks[:3]
    ]
    fn2 = Counter(tmp_path / "2.log")
    run_tasks(changed + tasks[3:], exp.ctx, _checkpoint(exp, path), task_fn=fn2)
    assert fn2.calls == [t.key for t in changed]


def test_checkpoint_of_another_run_is_refused(data: Data, tmp_path: Path) -> None:
    exp = _experiment(data)
    path = tmp_path / "c.jsonl"
    _checkpoint(exp, path)
    other = dataclasses.replace(exp, ctx=dataclasses.replace(exp.ctx, seed=6))
    with pytest.raises(ConfigError, match=r"another run .*seed"):
        _checkpoint(other, path)
    assert _checkpoint(other, path, restart=True).records == {}


def test_execute_task_records_a_failed_localisation(
    data: Data, monkeypatch: pytest.MonkeyPatch
) -> None:
    import lbl.fovopt
    from lbl.errors import LocalisationError

    def fail(*args: object, **kwargs: object) -> None:
        raise LocalisationError("no GNSS fix with a heading to start from")

    exp = _experiment(data)
    monkeypatch.setattr(lbl.fovopt, "localise", fail)
    rec = execute_task(exp.grid_tasks()[0], exp.ctx)
    assert rec["mu_m"] is None and "no GNSS fix" in rec["failure"]


def test_unreadable_input_stops_the_run(data: Data, tmp_path: Path) -> None:
    from lbl.errors import FormatError

    exp = _experiment(data)
    ctx = dataclasses.replace(exp.ctx, map_path=str(tmp_path / "gone.gml"))
    with pytest.raises(FormatError):
        execute_task(exp.grid_tasks()[0], ctx)


# --------------------------------------------------------------------------------------------
# Errors: one line, exit 1 (click usage errors exit 2)


def test_errors(data: Data, tmp_path: Path) -> None:
    run = CliRunner().invoke
    res = run(lbl, _args(data, tmp_path / "r.txt"))
    assert res.exit_code == 2 and ".json or .parquet" in res.output
    res = run(lbl, [*_args(data, tmp_path / "r.json")[:-4], "--grid", "h=1:2", "--workers", "0"])
    assert res.exit_code == 1 and "NAME=START:STOP:STEP" in res.output
    res = run(lbl, [*_args(data, tmp_path / "r.json"), "--hold-out", "2"])
    assert res.exit_code == 1 and "leaves none" in res.output
    res = run(lbl, [*_args(data, tmp_path / "r.json"), "--weather", "dry,wet"])
    assert res.exit_code == 2 and "2 weather(s) for 4 drive(s)" in res.output
    noref = tmp_path / "noref.drive"
    from formats.drive import read_drive

    write_drive(dataclasses.replace(read_drive(data.drives[0]), reference=None), noref)
    res = run(lbl, ["fov-opt", str(noref), "--map", str(data.map), "-o", str(tmp_path / "x.json")])
    assert res.exit_code == 1 and "no reference" in res.output
    assert res.output.count("\n") == 1
