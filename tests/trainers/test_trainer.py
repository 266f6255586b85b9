"""The trial loop, configs, registry contract, resume and CLI."""
from __future__ import annotations

import dataclasses
import inspect
import json
import subprocess
import sys

import pytest
import torch

from torchrl_falcon.cli import main
from torchrl_falcon.trainers import ENVS, LEARNERS, ExperimentConfig, Trainer, apply_overrides, load_config
from torchrl_falcon.trainers.config import CONFIG_DIR, experiment_config, read_config
from torchrl_falcon.trainers.sweep import _departures, minefield_params
from torchrl_falcon.modules import make_config


def tiny(tmp_path, *extra, name="run"):
    return apply_overrides(ExperimentConfig(), ["agents=2", "trials=6", "seeds=2", "window=3", "progress=false",
                                                "logging.figures=false", f"out={tmp_path / name}", *extra])


@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_every_learner_runs_a_few_trials(tmp_path, learner):
    cfg = tiny(tmp_path, f"learner={learner}")
    summary = Trainer(cfg).train()
    assert summary["trials"] == 6 and 0.0 <= summary["success"] <= 1.0
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("trial,success,success_std,normalized_steps") and len(rows) == 3
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["learner"] == learner


@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_learner_contract_masks_and_state_dict(learner):
    env_entry = ENVS["minefield"]
    env = env_entry.make(env_entry.config(num_agents=3), batch_size=4, seed=0, device="cpu")
    a = LEARNERS[learner].cls(env, LEARNERS[learner].config(), seed=5)
    td = env.reset()
    for _ in range(15):  # masked actions are never chosen
        td = a.policy(td)
        chosen = td["agents", "action_mask"].gather(-1, td["agents", "action"][..., None])
        assert chosen.all()
        step, td = env.step_and_maybe_reset(td)
        a.update(step.unsqueeze(-1))
    b = LEARNERS[learner].cls(env, LEARNERS[learner].config(), seed=6)
    b.load_state_dict(a.state_dict())
    probe = env.reset()
    assert torch.equal(a.policy(probe.clone())["agents", "action"], b.policy(probe.clone())["agents", "action"])


def test_resume_is_bit_exact(tmp_path):
    straight = Trainer(tiny(tmp_path, "learner=td_falcon", "trials=12", "checkpoint_every=4", name="a")).train()

    def stop_at_five(trainer, rows):
        if int(trainer.recorder.completed().min()) >= 5:
            trainer._stop = True  # what Ctrl-C sets

    with pytest.raises(KeyboardInterrupt):
        Trainer(tiny(tmp_path, "learner=td_falcon", "trials=12", "checkpoint_every=4", name="b"),
                callbacks=[stop_at_five]).train()
    partial = (tmp_path / "b" / "metrics.csv").read_text().splitlines()
    assert len(partial) == 2  # the first window survived the interruption
    resumed = Trainer(apply_overrides(ExperimentConfig(), [f"resume={tmp_path / 'b'}"])).train()
    drop = ("wall_time_s", "agent_steps_per_s")
    assert {k: v for k, v in resumed.items() if k not in drop} == {k: v for k, v in straight.items() if k not in drop}
    cols = lambda p: [line.split(",")[:15] for line in p.read_text().splitlines()]  # noqa: E731
    assert cols(tmp_path / "a" / "metrics.csv") == cols(tmp_path / "b" / "metrics.csv")


def test_cli_ctrl_c_exits_130_with_a_checkpoint_and_no_traceback(tmp_path, monkeypatch, capsys):
    """Ctrl-C during ``torchrl-falcon train`` (the trainer's stop flag, set at trial 3 of 6):
    the checkpoint is saved, the CLI says how to resume and exits with 130 (the shell's code
    for SIGINT) instead of a traceback, and the resumed run finishes."""
    from torchrl_falcon import cli

    init = Trainer.__init__

    def with_ctrl_c(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.callbacks.append(lambda tr, rows: setattr(tr, "_stop", int(tr.recorder.completed().min()) >= 3))

    monkeypatch.setattr(Trainer, "__init__", with_ctrl_c)
    out = tmp_path / "run"
    args = ["train", "agents=2", "trials=6", "seeds=2", "window=3", "progress=false", "logging.figures=false",
            f"out={out}"]
    assert cli.main(args) == 130
    printed = capsys.readouterr()
    assert f"resume={out}" in printed.out and "Traceback" not in printed.err
    assert printed.err.strip() == "torchrl-falcon: interrupted"
    assert (out / "checkpoint").is_dir() and not (out / "summary.json").exists()
    monkeypatch.setattr(Trainer, "__init__", init)
    assert cli.main(["train", f"resume={out}"]) == 0
    assert json.loads((out / "summary.json").read_text())["trials"] == 6


def test_resume_after_a_hard_kill_logs_each_window_once(tmp_path):
    """A run killed between checkpoints (no Ctrl-C, so no final checkpoint) has logged
    windows past its last checkpoint; resuming logs them again exactly once."""
    straight = Trainer(tiny(tmp_path, "learner=td_falcon", "trials=12", "checkpoint_every=6", name="a")).train()

    def kill_at_ten(trainer, rows):
        if int(trainer.recorder.completed().min()) >= 10:
            raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        Trainer(tiny(tmp_path, "learner=td_falcon", "trials=12", "checkpoint_every=6", name="b"),
                callbacks=[kill_at_ten]).train()
    assert len((tmp_path / "b" / "metrics.csv").read_text().splitlines()) == 4  # windows 3, 6, 9 (checkpoint at 6)
    resumed = Trainer(apply_overrides(ExperimentConfig(), [f"resume={tmp_path / 'b'}"])).train()
    drop = ("wall_time_s", "agent_steps_per_s")
    assert {k: v for k, v in resumed.items() if k not in drop} == {k: v for k, v in straight.items() if k not in drop}
    trials = [line.split(",")[0] for line in (tmp_path / "b" / "metrics.csv").read_text().splitlines()[1:]]
    assert trials == ["3", "6", "9", "12"]


def _learner_state(run):
    return Trainer.from_run(run).learner.state_dict()


def test_extending_a_finished_run_equals_a_straight_run(tmp_path):
    straight = Trainer(tiny(tmp_path, "learner=td_falcon", "trials=12", name="a")).train()
    Trainer(tiny(tmp_path, "learner=td_falcon", "trials=6", name="b")).train()
    resume = apply_overrides(ExperimentConfig(), [f"resume={tmp_path / 'b'}"])
    before = _learner_state(tmp_path / "b")
    again = Trainer(resume).train()  # a finished run resumed as it is: no extra batch is learned
    assert again["trials"] == 6
    after = _learner_state(tmp_path / "b")
    assert all(torch.equal(before[k], after[k]) for k in before if isinstance(before[k], torch.Tensor))
    extended = Trainer(resume, trials=12).train()
    drop = ("wall_time_s", "agent_steps_per_s")
    assert {k: v for k, v in extended.items() if k not in drop} == {k: v for k, v in straight.items() if k not in drop}
    cols = lambda p: [line.split(",")[:15] for line in p.read_text().splitlines()]  # noqa: E731
    assert cols(tmp_path / "a" / "metrics.csv") == cols(tmp_path / "b" / "metrics.csv")
    assert read_config(tmp_path / "b" / "config.json").trainer.trials == 12
    a, b = _learner_state(tmp_path / "a"), _learner_state(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a if isinstance(a[k], torch.Tensor))
    with pytest.raises(ValueError, match="below the 12 trials"):
        Trainer(resume, trials=9).train()
    with pytest.raises(ValueError, match="cfg.trainer.resume is not set"):
        Trainer(tiny(tmp_path, name="c"), trials=9)
    with pytest.raises(ValueError, match="trials=0 must be None or an int >= 1"):
        Trainer(resume, trials=0)


def test_records_of_reads_the_trial_records_without_building_the_run(tmp_path, monkeypatch):
    """``Trainer.records_of`` loads the same records as ``from_run`` but builds no env or learner."""
    Trainer(tiny(tmp_path, "learner=td_falcon", "trials=6", name="a")).train()
    full = Trainer.from_run(tmp_path / "a").recorder
    import dataclasses

    from torchrl_falcon.trainers import registry

    # building the learner or the env would now fail
    monkeypatch.setitem(registry.LEARNERS, "td_falcon", dataclasses.replace(registry.LEARNERS["td_falcon"], cls=None))
    monkeypatch.setitem(registry.ENVS, "minefield", dataclasses.replace(registry.ENVS["minefield"], cls=None))
    cfg, recorder = Trainer.records_of(tmp_path / "a")
    assert cfg.trainer.trials == 6 and recorder.window == full.window
    assert recorder.records.keys() == full.records.keys()
    for k in full.records:  # NaN where a trial has no value (steps of a failed trial)
        torch.testing.assert_close(recorder.records[k], full.records[k], rtol=0, atol=0, equal_nan=True)
    assert torch.equal(recorder.counts, full.counts) and int(recorder.completed().min()) == 6
    with pytest.raises(ValueError, match="holds no config.json and checkpoint/"):
        Trainer.records_of(tmp_path / "missing")


def test_sweep_extends_a_shorter_run_of_the_same_config(tmp_path):
    from torchrl_falcon.trainers.sweep import run_one

    base = ["learner=td_falcon", "agents=2", "seeds=2", "window=3", "progress=false", "logging.figures=false"]
    straight = run_one(base + ["trials=9", f"out={tmp_path / 'a'}"], verbose=False)
    run_one(base + ["trials=6", f"out={tmp_path / 'b'}"], verbose=False)
    extended = run_one(base + ["trials=9", f"out={tmp_path / 'b'}"], verbose=False)
    drop = ("wall_time_s", "agent_steps_per_s")
    assert {k: v for k, v in extended.items() if k not in drop} == {k: v for k, v in straight.items() if k not in drop}
    again = run_one(base + ["trials=9", f"out={tmp_path / 'b'}"], verbose=False)  # reused as it is
    assert json.dumps(again) == json.dumps(extended)


def test_an_interrupted_extension_is_resumed_not_reused(tmp_path):
    """Extending a finished run and stopping it part-way leaves no finished-looking summary:
    the sweep then resumes it to the full length, equal to a straight run."""
    from torchrl_falcon.trainers.sweep import run_one, summary_on_disk

    base = ["learner=td_falcon", "agents=2", "seeds=2", "window=3", "progress=false", "logging.figures=false"]
    straight = run_one(base + ["trials=12", f"out={tmp_path / 'a'}"], verbose=False)
    run_one(base + ["trials=6", f"out={tmp_path / 'b'}"], verbose=False)

    def stop_at_nine(trainer, rows):
        if int(trainer.recorder.completed().min()) >= 9:
            trainer._stop = True  # what Ctrl-C sets

    resume = apply_overrides(ExperimentConfig(), [f"resume={tmp_path / 'b'}"])
    with pytest.raises(KeyboardInterrupt):
        Trainer(resume, callbacks=[stop_at_nine], trials=12).train()
    assert not (tmp_path / "b" / "summary.json").exists()
    assert json.loads((tmp_path / "b" / "summary_6.json").read_text())["trials"] == 6  # the 6-trial run's, kept
    assert summary_on_disk(tmp_path / "b")["partial"] == 9
    resumed = run_one(base + ["trials=12", f"out={tmp_path / 'b'}"], verbose=False)
    drop = ("wall_time_s", "agent_steps_per_s")
    assert {k: v for k, v in resumed.items() if k not in drop} == {k: v for k, v in straight.items() if k not in drop}
    # a folder left by an older trainer (the 6-trial summary still beside a 12-trial config) is not reused
    run_one(base + ["trials=6", f"out={tmp_path / 'c'}"], verbose=False)
    stale = (tmp_path / "c" / "summary.json").read_text()
    Trainer(apply_overrides(ExperimentConfig(), [f"resume={tmp_path / 'c'}"]), trials=12).train()
    (tmp_path / "c" / "summary.json").write_text(stale)
    assert run_one(base + ["trials=12", f"out={tmp_path / 'c'}"], verbose=False)["trials"] == 12
    # and the report reads the metrics past a stale summary as a partial run
    (tmp_path / "c" / "summary.json").write_text(stale)
    assert summary_on_disk(tmp_path / "c")["partial"] == 12


def test_csv_and_tensorboard_loggers(tmp_path):
    Trainer(tiny(tmp_path, "learner=random", "logging.loggers=csv,tensorboard")).train()
    scalars = tmp_path / "run" / "logs" / "scalars" / "train"
    assert {"success.csv", "success_std.csv", "normalized_steps.csv", "mine.csv", "collision.csv",
            "timeout.csv"} <= {p.name for p in scalars.iterdir()}
    first = (scalars / "success.csv").read_text().splitlines()[0].split(",")
    assert first[0] == "3" and 0.0 <= float(first[1]) <= 1.0
    assert any((tmp_path / "run" / "tensorboard").rglob("events.out.tfevents*"))


def test_env_config_parity():
    for name, entry in ENVS.items():
        params = inspect.signature(entry.cls if inspect.isfunction(entry.cls) else entry.cls.__init__).parameters
        ctor = {k: p.default for k, p in params.items() if k not in ("self", "batch_size", "device", "seed")
                and p.kind is p.KEYWORD_ONLY}
        fields = {f.name: f.default for f in dataclasses.fields(entry.config)}
        assert fields == ctor, name


def test_td_falcon_config_parity():
    from torchrl_falcon.modules.td_falcon_config import TDFalconConfig
    from torchrl_falcon.trainers.td_falcon_learner import TDFalconLearnerConfig

    learner_fields = {f.name for f in dataclasses.fields(TDFalconLearnerConfig)}
    assert {f.name for f in dataclasses.fields(TDFalconConfig)} <= learner_fields


def test_overrides_and_errors():
    cfg = apply_overrides(ExperimentConfig(), ["agents=4", "reward=delayed", "trials=50", "env.size=32",
                                               "learner.rho=0.5,0.2,0.5", "logging.loggers=csv,tensorboard"])
    assert (cfg.env_options.num_agents, cfg.env_options.reward_scheme, cfg.env_options.size) == (4, "delayed", 32)
    assert cfg.learner_options.rho == (0.5, 0.2, 0.5) and cfg.logging.loggers == ("csv", "tensorboard")
    assert apply_overrides(cfg, ["learner=random"]).learner == "random"
    for spelled in ("(0.2, 0.2, 0.9)", "[0.2,0.2,0.9]"):
        assert apply_overrides(cfg, [f"learner.rho={spelled}"]).learner_options.rho == (0.2, 0.2, 0.9)
    for bad, match in ((["agentz=3"], "unknown option 'agentz'"), (["trials=abc"], "trainer.trials='abc'"),
                       (["trials=0"], "trainer.trials=0"), (["env=grid"], "env='grid'"),
                       (["learner=dqn"], "learner='dqn'"), (["logging.loggers=wandb"], "wandb"),
                       (["trials"], "key=value"), (["env.colour=red"], "env.colour"),
                       (["target_range=maybe"], "bool")):
        with pytest.raises(ValueError, match=match):
            apply_overrides(ExperimentConfig(), bad)


def test_named_configs_load_and_round_trip(tmp_path):
    names = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
    assert names
    for name in names:
        cfg = load_config(name)
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(cfg.to_dict()))
        assert read_config(path) == cfg
    with pytest.raises(ValueError, match="named configs"):
        load_config("no_such_config")


def test_readout_options_are_a_section_of_their_own(tmp_path):
    """TD-FALCON's readout options sit under ``learner.readout``: on the command line with one
    more dot (or a bare ``readout.FIELD``), in a file as ``[learner.readout]``, whose fields an
    ``extends`` changes one by one; they reach the policy's config, and the old flat names fail,
    naming the section."""
    cfg = apply_overrides(ExperimentConfig(), ["learner.readout.tie_break=upper", "readout.value=center"])
    assert (cfg.learner_options.readout.tie_break, cfg.learner_options.readout.value) == ("upper", "center")
    assert cfg.learner_options.readout.part_vigilance is None  # left to the parameter set
    env = ENVS["minefield"].make(cfg.env_options, batch_size=1, seed=0, device="cpu")
    policy = LEARNERS["td_falcon"].cls(env, cfg.learner_options, seed=0).policy
    assert policy.config.readout.tie_break == "upper" and policy.net.value_readout == "center"
    default = experiment_config(["learner.readout.fallback_keep=mine_sonar[@]"])  # the best set
    best = LEARNERS["td_falcon"].cls(ENVS["minefield"].make(default.env_options, batch_size=1, seed=0, device="cpu"),
                                     default.learner_options, seed=0).policy
    assert best.config.readout == make_config("best", readout=dict(fallback_keep=("mine_sonar[@]",))).readout
    child = tmp_path / "child.toml"
    child.write_text('extends = "pursuit_cat_catchable"\n[learner.readout]\nfallback_keep = "prey_bearing"\n')
    base, changed = load_config("pursuit_cat_catchable").learner_options, load_config(str(child)).learner_options
    assert base.readout.part_fallback is True and base.readout.fallback_keep == "sonar[@?],prey_bearing,distance_bins"
    assert changed.readout == dataclasses.replace(base.readout, fallback_keep="prey_bearing")
    assert dataclasses.replace(changed, readout=base.readout) == base
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(cfg.to_dict()))
    assert read_config(path) == cfg
    upper = tmp_path / "upper.toml"  # a named set's departures from the paper's config name readout fields one by one
    upper.write_text('extends = "minefield"\n[learner.readout]\ntie_break = "upper"\n')
    assert _departures(str(upper)) == [*minefield_params("best", "immediate"), "learner.readout.tie_break=upper"]
    for bad, match in ((["learner.part_vigilance=mine_sonar:0.9"], "learner.readout.part_vigilance"),
                       (["tie_break=upper"], "learner.readout.tie_break"),
                       (["learner.readout=upper"], "unknown option 'learner.readout'"),
                       (["learner.readout.tiebreak=upper"], "valid learner options"),
                       (["learner.readout.tie_break=first"], None)):
        if match is None:  # the value is checked where the policy is built, naming the field
            opts = apply_overrides(ExperimentConfig(), bad).learner_options
            with pytest.raises(ValueError, match="readout.tie_break='first'"):
                LEARNERS["td_falcon"].cls(env, opts, seed=0)
            continue
        with pytest.raises(ValueError, match=match):
            apply_overrides(ExperimentConfig(), bad)


def test_a_config_extends_another(tmp_path):
    """``extends`` starts from another config: listed options change, the rest stay; a learner
    section naming another learner replaces the base's; a cycle is refused."""
    child = tmp_path / "child.toml"
    child.write_text('extends = "minefield_lab"\n[env]\nnum_mines = 3\n[trainer]\ntrials = 7\n')
    cfg, base = load_config(str(child)), load_config("minefield_lab")
    assert (cfg.env_options.num_mines, cfg.trainer.trials, cfg.trainer.seeds) == (3, 7, base.trainer.seeds)
    assert cfg.learner_options == base.learner_options and cfg.env_options.size == base.env_options.size
    other = tmp_path / "other.toml"
    other.write_text(f'extends = "{child}"\n[learner]\nname = "rprop"\n')
    assert load_config(str(other)).learner == "rprop" and load_config(str(other)).env_options.num_mines == 3
    loop = tmp_path / "loop.toml"
    loop.write_text(f'extends = "{loop}"\n')
    with pytest.raises(ValueError, match="without a cycle"):
        load_config(str(loop))


def test_cli_train_keeps_the_run_an_out_folder_holds(tmp_path, capsys):
    """``train`` into a folder that holds a run never overwrites it: the same experiment,
    finished, prints its summary; unfinished or of another length, the error gives the resume
    command; another experiment is refused."""
    out = tmp_path / "r"
    base = ["train", "learner=random", "agents=2", "trials=4", "seeds=2", "window=2", "progress=false",
            "logging.figures=false", f"out={out}"]
    assert main(base) == 0
    metrics = (out / "metrics.csv").read_text()
    capsys.readouterr()
    assert main([*base[:-1], "progress=true", f"out={out}"]) == 0  # the bar is not part of the experiment
    assert "holds this experiment, finished" in capsys.readouterr().out
    for change, message in (("trials=6", f"resume={out} trials=6"), ("agents=3", "holds another experiment")):
        assert main([*base, change]) == 2
        assert message in capsys.readouterr().err
    assert (out / "metrics.csv").read_text() == metrics
    assert main(["train", f"resume={out}", "trials=6"]) == 0
    assert len((out / "metrics.csv").read_text().splitlines()) == 4  # trials 2, 4, 6


def test_cli_train_plot_and_errors(tmp_path, capsys):
    run = [sys.executable, "-m", "torchrl_falcon.cli"]
    out = subprocess.run(run + ["train", "learner=random", "agents=2", "trials=4", "seeds=2", "window=2",
                                "progress=false", f"out={tmp_path / 'r'}"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "success" in out.stdout and (tmp_path / "r" / "curves.png").exists()
    out = subprocess.run(run + ["plot", str(tmp_path / "r"), "--out", str(tmp_path / "p.png")],
                         capture_output=True, text=True)
    assert out.returncode == 0 and (tmp_path / "p.png").exists()
    out = subprocess.run(run + ["train", f"resume={tmp_path / 'r'}", "trials=6"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert read_config(tmp_path / "r" / "config.json").trainer.trials == 6
    assert (tmp_path / "r" / "metrics.csv").read_text().splitlines()[-1].startswith("6,")
    # the errors and --help in-process (same main(), same exit codes and messages; a fresh
    # interpreter per call cost about 8 s each)
    def cli(*argv):
        code = main(list(argv))
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    code, _, err = cli("train", f"resume={tmp_path / 'r'}", "agents=3")
    assert code == 2 and "beside it give only trials=N" in err
    code, _, err = cli("train", "trials=4", "window=2", "learner.readout.part_vigilance=mine_sonar")
    assert code == 2 and "'part:rho' items" in err
    code, _, err = cli("train", "trials=4", "learner.readout.part_vigilance=mine_sonar:0.9")
    assert code == 2 and "trainer.trials=4 is below trainer.window=100" in err
    code, _, err = cli("train", "trialz=3")
    assert code == 2 and "unknown option 'trialz'" in err
    with pytest.raises(SystemExit) as exit_info:
        cli("train", "--help")
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "env.num_mines" in out and "learner.rho" in out and "trainer.checkpoint_every" in out
    # TD-FALCON's options: each once, the paper's before the extensions
    import dataclasses

    from torchrl_falcon.modules.td_falcon_config import PAPER_OPTIONS, ReadoutConfig, TDFalconConfig
    section = out[out.index("learner (td_falcon):"):].split("\n\n")[0]
    paper, extensions = section.index("the paper's options"), section.index("extensions beyond the paper")
    readout = section.index("the readout extensions")
    for f in dataclasses.fields(TDFalconConfig):
        if f.name == "readout":  # a section of its own, listed field by field after the other extensions
            for g in dataclasses.fields(ReadoutConfig):
                assert section.count(f"learner.readout.{g.name}=None") == 1 and \
                    section.index(f"learner.readout.{g.name}=") > readout > extensions, g.name
            continue
        at = section.index(f"learner.{f.name}=")
        assert section.count(f"learner.{f.name}=") == 1
        assert (paper < at < extensions) if f.name in PAPER_OPTIONS else extensions < at < readout, f.name

def test_lookahead_aid_runs_for_the_learners_that_apply_it(tmp_path):
    for learner in sorted(LEARNERS):
        cfg = tiny(tmp_path, f"learner={learner}", "env.lookahead=true", name=learner)
        if LEARNERS[learner].cls.supports_lookahead:
            assert Trainer(cfg).train()["trials"] == 6
        else:
            with pytest.raises(ValueError, match=f"env.lookahead=true is an aid that learner='{learner}'"):
                Trainer(cfg).train()
    assert {k for k, v in LEARNERS.items() if v.cls.supports_lookahead} >= {"td_falcon", "bp", "rprop"}


@pytest.mark.parametrize("reward", ["immediate", "delayed"])
def test_named_minefield_variants_run_and_carry_their_switches(tmp_path, reward):
    """Every named set of the minefield examples builds a valid config under both rewards, runs
    a few trials, and sets what it names (the lab code's TD target under delayed reward, and
    the rays_mean set's sample mean of r under immediate reward)."""
    from torchrl_falcon.trainers.sweep import MINEFIELD_VARIANTS, config_of, minefield_params

    for name in MINEFIELD_VARIANTS:
        items = [f"config=minefield_{reward}", *minefield_params(name, reward), "agents=2", "trials=4", "seeds=2",
                 "window=2", "progress=false", "logging.figures=false", f"out={tmp_path / name}"]
        cfg = config_of(items)
        assert cfg.env_options.move_order == "turns"
        assert Trainer(cfg).train()["trials"] == 4

    def resolved(name):  # the env options and the TD-FALCON parameters the learner is built with
        cfg = config_of([f"config=minefield_{reward}", *minefield_params(name, reward), "agents=1", "seeds=1"])
        env = ENVS["minefield"].make(cfg.env_options, batch_size=1, seed=0, device="cpu")
        return cfg.env_options, LEARNERS["td_falcon"].cls(env, cfg.learner_options, seed=0).policy.config

    _, mean = resolved("rays_mean")
    assert mean.readout.part_fallback is True and mean.value_learning == "replace"
    assert mean.td_discount == (0.9 if reward == "delayed" else 0.0) and mean.reward_as_target is False
    _, keep = resolved("rays_keep")
    assert keep.readout.fallback_keep == ("mine_sonar[@]", "vehicle_sonar[@]")
    assert make_config(keep, readout=dict(fallback_keep=())) == mean  # rays_mean plus the kept rays
    ranged_env, ranged = resolved("rays_range")
    assert ranged_env.target_range is True and ranged.readout.part_vigilance[-1] == ("target_range", 0.9)
    assert make_config(ranged, readout=dict(part_vigilance=keep.readout.part_vigilance)) == keep
    near_env, near = resolved("rays_near")
    assert near_env.target_range_cap == 2 and near == ranged
    assert dataclasses.replace(near_env, target_range_cap=None) == ranged_env
    best_env, best = resolved("best")  # the named config `minefield`: rays_near with the plain TD update
    assert best_env == near_env and best == dataclasses.replace(near, td_update="plain")


@pytest.mark.parametrize("reward", ["immediate", "delayed"])
def test_the_default_experiment_is_the_best_set(reward):
    """``torchrl-falcon train`` without ``config=`` runs the best set (``best``) on the
    minefield, under either reward, with its delayed-reward γ unless one is given; the paper's
    reading stays the env constructor's default and the named ``minefield_*`` configs'."""
    from torchrl_falcon.trainers.config import experiment_config
    from torchrl_falcon.trainers.sweep import config_of, minefield_params

    def built(cfg):
        env = ENVS[cfg.env].make(cfg.env_options, batch_size=1, seed=0, device="cpu")
        return cfg.env_options, LEARNERS[cfg.learner].cls(env, cfg.learner_options, seed=0).policy.config

    default = built(experiment_config([f"reward={reward}", "agents=1", "seeds=1"]))
    variant = built(config_of([f"config=minefield_{reward}", *minefield_params("best", reward), "agents=1"]))
    assert default == variant
    assert default[1].td_discount == (0.9 if reward == "delayed" else 0.0)
    given = built(experiment_config([f"reward={reward}", "agents=1", "learner.td_discount=0.5"]))
    assert given[1].td_discount == 0.5  # a value given explicitly is kept
    assert experiment_config(["env=minefield", "learner=td_falcon"]).learner_options.params == "best"
    assert experiment_config(["env=pursuit"]) == load_config("pursuit_cat")
    paper = experiment_config([f"config=minefield_{reward}"])
    env_defaults = {k: v.default for k, v in inspect.signature(ENVS["minefield"].cls.__init__).parameters.items()}
    assert all(getattr(paper.env_options, k) == env_defaults[k] for k in ("move_order", "initial_heading",
                                                                          "target_range", "target_range_cap"))
    assert paper.learner_options.params == "paper"


def test_the_loop_collector_hands_over_the_steps_a_stacking_collector_gives():
    """``step_collector`` writes each step to its hand-off instead of stacking a ``[B, 1]`` batch,
    and calls the policy once as a stacking collector does while it builds its buffers: the
    steps are those of TorchRL's stacking ``Collector``, key for key and value for value."""
    from torchrl.collectors import Collector

    from torchrl_falcon.envs import MinefieldEnv
    from torchrl_falcon.modules import TDFalconPolicy
    from torchrl_falcon.trainers.trial_loop import StepHandoff, step_collector

    def stacked():
        env = MinefieldEnv(num_agents=3, batch_size=[4], seed=2)
        policy = TDFalconPolicy.for_env(env, "lab", seed=5)
        it = iter(Collector(env, policy, frames_per_batch=4, total_frames=-1, auto_register_policy_transforms=False,
                            track_traj_ids=False, return_same_td=True))
        return policy, lambda: next(it)[:, 0].clone()

    def handed():
        env = MinefieldEnv(num_agents=3, batch_size=[4], seed=2)
        policy = TDFalconPolicy.for_env(env, "lab", seed=5)
        collector, handoff = step_collector(env, policy, 4)
        it = iter(collector)
        return policy, lambda: (next(it), handoff.pop())[1].clone()

    (pa, a), (pb, b) = stacked(), handed()
    for _ in range(60):  # learning between steps, as the loop does
        x, y = a(), b()
        assert set(x.keys(True, True)) == set(y.keys(True, True))
        for key in x.keys(True, True):  # NaN: an inactive agent's action_value, in both
            u, v = x[key], y[key]
            same = torch.equal(u.isnan(), v.isnan()) and torch.equal(u.nan_to_num(-7.0), v.nan_to_num(-7.0)) \
                if u.is_floating_point() else torch.equal(u, v)
            assert u.dtype == v.dtype and same, key
        pa.update(x)
        pb.update(y)
    h = StepHandoff()
    with pytest.raises(RuntimeError, match="without writing a step"):
        h.pop()
    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
    h.add(env.reset())
    h.add(env.reset())
    assert h.pop().batch_size == (3, 2)  # a learner of two steps per batch gets them stacked [B, T]
