"""Runs that crash, lose a checkpoint or fill the disk resume to the numbers of a straight run."""
import csv
import errno
import random
import signal
import subprocess
import sys
import time

import pytest

from torchrl_falcon.trainers import Trainer
from torchrl_falcon.trainers import checkpoints
from torchrl_falcon.trainers.checkpoints import intact_checkpoint
from torchrl_falcon.trainers.config import experiment_config

BASE = ["config=minefield_lab", "agents=2", "seeds=2", "trials=12", "window=2", "trainer.checkpoint_every=2",
        "progress=false", "logging.figures=false", "threads=1"]
TIMINGS = ("wall_time", "agent_steps_per_s")


def _metrics(folder):
    with open(folder / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMINGS} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    Trainer(experiment_config([*BASE, f"out={out}"])).train()
    return _metrics(out)


def _rows(folder) -> list:
    try:
        return (folder / "metrics.csv").read_text().splitlines()[1:]
    except FileNotFoundError:
        return []


def _crash_at(trial):
    def callback(trainer, rows):
        if rows and rows[-1]["trial"] >= trial:
            raise RuntimeError("crash")
    return callback


def _resume(out):
    return Trainer(experiment_config([f"resume={out}", "progress=false"])).train()


def test_a_corrupted_checkpoint_falls_back_to_the_previous_one(tmp_path, straight):
    with pytest.raises(RuntimeError, match="crash"):
        Trainer(experiment_config([*BASE, f"out={tmp_path}"]), callbacks=[_crash_at(9)]).train()
    assert (tmp_path / "checkpoint").is_dir() and (tmp_path / "checkpoint.prev").is_dir()
    victim = max((p for p in (tmp_path / "checkpoint").rglob("*") if p.is_file() and p.name != "digest.json"),
                 key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])  # truncated
    with pytest.warns(UserWarning, match=r"does not match its digest.*resuming from checkpoint.prev"):
        summary = _resume(tmp_path)
    assert summary["trials"] == 12 and _metrics(tmp_path) == straight


def test_no_intact_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(RuntimeError, match="crash"):
        Trainer(experiment_config([*BASE, "trainer.checkpoint_every=4", f"out={tmp_path}"]),
                callbacks=[_crash_at(5)]).train()
    for name in ("checkpoint", "checkpoint.prev"):
        for p in (tmp_path / name).rglob("*.json"):
            if p.name == "digest.json":
                continue
            p.write_text("{")
    with pytest.raises(ValueError, match="holds no intact checkpoint to resume from"):
        intact_checkpoint(tmp_path)


def test_a_crash_between_the_checkpoint_renames_resumes(tmp_path, monkeypatch, straight):
    calls = []
    real = checkpoints._move

    def move(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # the second save: checkpoint -> .prev done, .next -> checkpoint not yet
            raise RuntimeError("crash while renaming")
        return real(src, dst)

    monkeypatch.setattr(checkpoints, "_move", move)
    with pytest.raises(RuntimeError, match="crash while renaming"):
        Trainer(experiment_config([*BASE, f"out={tmp_path}"])).train()
    monkeypatch.setattr(checkpoints, "_move", real)
    assert not (tmp_path / "checkpoint").exists() and intact_checkpoint(tmp_path).name == "checkpoint.next"
    _resume(tmp_path)
    assert _metrics(tmp_path) == straight


def test_a_full_disk_stops_the_run_clearly_and_keeps_the_checkpoint(tmp_path, monkeypatch, straight):
    real = Trainer._log
    count = []

    def log(self, rows):
        count.append(1)
        if len(count) == 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, rows)

    monkeypatch.setattr(Trainer, "_log", log)
    with pytest.raises(ValueError, match=r"no space left on the device while writing metrics.csv.*resume="):
        Trainer(experiment_config([*BASE, f"out={tmp_path}"])).train()
    monkeypatch.setattr(Trainer, "_log", real)
    assert intact_checkpoint(tmp_path).name == "checkpoint"
    _resume(tmp_path)  # space freed: the run goes on from its last checkpoint
    assert _metrics(tmp_path) == straight


def test_sigkill_at_random_moments_then_resume_equals_a_straight_run(tmp_path, straight):
    """``torchrl-falcon train`` killed with SIGKILL three times at random moments (during a step,
    a log or a checkpoint write) and resumed after each ends with the straight run's metrics."""
    rng = random.Random(0)
    cmd = [sys.executable, "-m", "torchrl_falcon.cli", "train", *BASE]
    log = open(tmp_path.parent / f"{tmp_path.name}.stderr", "w")
    procs = [subprocess.Popen([*cmd, f"out={tmp_path}"], stdout=subprocess.DEVNULL, stderr=log)]
    for target in (1, 3, 5):  # of the 6 windows: kill soon after the run has logged this many
        while len(_rows(tmp_path)) < target:
            assert procs[-1].poll() is None, "the run ended before it could be killed"
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 0.4))  # a random moment: in a step, a log or a checkpoint write
        procs[-1].send_signal(signal.SIGKILL)
        procs[-1].wait()
        again = [f"resume={tmp_path}"] if checkpoints.has_checkpoint(tmp_path) else \
            [*BASE, f"out={tmp_path}"]  # killed before its first checkpoint: it starts again
        procs.append(subprocess.Popen([*cmd[:4], *again], stdout=subprocess.DEVNULL, stderr=log))
    assert procs[-1].wait(timeout=600) == 0, open(log.name).read()[-2000:]
    assert _metrics(tmp_path) == straight
