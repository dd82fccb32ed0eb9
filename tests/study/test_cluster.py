"""`pepso study --launcher submitit_*`: the runs as submitit jobs (study/cluster.py). SLURM cannot run
here: what it would be sent is tested against what the user asked for (the sbatch scripts submitit
itself writes, and the parameters and dependencies the real submission path hands submitit)."""

from __future__ import annotations

import re
import signal

import pytest

from pepso_lightning.errors import InputError
from pepso_lightning.study import cluster
from pepso_lightning.study.mechanism import get_mechanism_preset, plan_mechanism_runs
from pepso_lightning.study.presets import get_preset
from pepso_lightning.study.runner import RunSpec, plan_runs


def _spec(run_id, after=()):
    return RunSpec(run_id, "grid", "a", 0, "user", None, (), tuple(after))


def test_phases_put_each_run_after_the_runs_it_reads():
    runs = [_spec("p"), _spec("a"), _spec("b", ["a"]), _spec("c", ["b"]), _spec("d", ["p", "done"])]
    assert [[s.run_id for s in wave] for wave in cluster.phases(runs)] == [["p", "a"], ["b", "d"], ["c"]]
    assert cluster.phases([]) == []


def test_slurm_options_by_submitit_s_names_or_a_yaml_file(tmp_path):
    (tmp_path / "slurm.yaml").write_text("partition: gpu\ntimeout_min: 90\nmem_gb: 16\n")
    options = cluster.parse_slurm_options([str(tmp_path / "slurm.yaml"), "gpus_per_node=1", "cpus_per_task=8"])
    assert options == {"partition": "gpu", "time": 90, "mem": 16, "gpus_per_node": 1, "cpus_per_task": 8}
    with pytest.raises(
        InputError, match=r"--slurm must be KEY=VALUE \(e.g. partition=gpu\) or a .yaml file, got 'partition'"
    ):
        cluster.parse_slurm_options(["partition"])
    with pytest.raises(InputError, match=r"--slurm must be parameters of submitit's SlurmExecutor, .*, got \['gpus'\]"):
        cluster._check_slurm_options({"gpus": 1})


def test_the_sbatch_scripts_hold_what_was_asked_and_phase_two_waits_for_phase_one(tmp_path):
    # The eq6 design: the shuffled control replays the PE-PSO run of its seed, so it is phase 2.
    preset = get_mechanism_preset("eq6-tiny")
    runs = plan_mechanism_runs(preset, tmp_path)
    options = cluster.parse_slurm_options(["partition=gpu", "timeout_min=60", "gpus_per_node=1", "cpus_per_task=8"])
    first, second = cluster.sbatch_scripts(runs, tmp_path, options)
    for script, count in ((first, 4), (second, 2)):  # 2 seeds x (conventional, pso) then 2 x shuffled
        assert "#SBATCH --partition=gpu" in script and "#SBATCH --time=60" in script
        assert "#SBATCH --gpus-per-node=1" in script and "#SBATCH --cpus-per-task=8" in script
        assert re.search(rf"#SBATCH --array=0-{count - 1}%\d+", script), script
    assert "--dependency" not in first and "#SBATCH --dependency=afterok:PHASE1" in second


class _FakeJob:
    def __init__(self, job_id):
        self.job_id = job_id


class _FakeExecutor:
    """Records what the real submission path hands submitit (one executor per phase)."""

    made: list[_FakeExecutor] = []

    def __init__(self, launcher, folder, options):
        self.options = dict(options)
        self.submitted = []
        _FakeExecutor.made.append(self)

    def map_array(self, fn, specs, studies, threads):
        first = 100 * len(_FakeExecutor.made)
        self.submitted = [s.run_id for s in specs]
        return [_FakeJob(f"{first}_{i}") for i in range(len(specs))]


def test_slurm_submission_hands_submitit_the_parameters_and_each_phase_s_dependency(tmp_path, monkeypatch):
    monkeypatch.setattr(cluster, "_executor", _FakeExecutor)
    monkeypatch.setattr(cluster, "prepare_datasets", lambda runs: None)
    _FakeExecutor.made = []
    runs = plan_runs(get_preset("tiny"), tmp_path)  # the hard pretraining, then the runs that load it
    options = {"partition": "gpu", "time": 60}
    lines = []
    times = cluster.submit_runs(
        runs, tmp_path, launcher="submitit_slurm", options=options, wait=False, log=lines.append
    )
    assert times == {}
    first, second = _FakeExecutor.made
    assert first.options == {"partition": "gpu", "time": 60} and "pretrain_hard" in first.submitted
    assert second.options == {"partition": "gpu", "time": 60, "dependency": "afterok:100"}
    assert all(r.startswith("hard/") for r in second.submitted) and len(first.submitted) + len(second.submitted) == 13
    assert lines == ["phase 1/2: 9 runs as SLURM job array 100", "phase 2/2: 4 runs as SLURM job array 200"]


def _masked(report: str) -> str:
    """A report without what describes the invocation rather than the runs: its command, machine, wall
    time and the runs' seconds (the fit-time column)."""
    kept = [line for line in report.splitlines() if not line.startswith(("Command:", "Machine:", "Wall time"))]
    return "\n".join(re.sub(r"\| [0-9.]+ \|$", "| (seconds) |", line) for line in kept)


@pytest.mark.slow
def test_submitit_local_writes_the_pool_s_report(tmp_path, monkeypatch):
    from pepso_lightning.cli.study import main

    monkeypatch.setenv("PEPSO_CACHE", str(tmp_path / "cache"))
    argv = ["--preset", "mechanism-tiny", "--seeds", "0"]
    assert main([*argv, "--out", str(tmp_path / "pool")]) == 0
    assert main([*argv, "--out", str(tmp_path / "pool"), "--launcher", "submitit_local", "--wait"]) == 0  # all done
    assert main([*argv, "--out", str(tmp_path / "local"), "--launcher", "submitit_local", "--wait"]) == 0
    pool, local = ((tmp_path / name / "report.md").read_text() for name in ("pool", "local"))
    assert _masked(pool) == _masked(local) and "`pso_pixel` - `conventional` (" in local
    for name in ("result.json", "provenance.json", "batch_losses.json", "overrides.json"):
        assert (tmp_path / "local" / "runs" / "pso_pixel" / "seed0" / name).is_file()


@pytest.mark.slow
def test_a_killed_job_is_made_again_alone_when_the_study_is_submitted_again(tmp_path, monkeypatch):
    monkeypatch.setenv("PEPSO_CACHE", str(tmp_path / "cache"))
    preset = get_mechanism_preset("mechanism-tiny").replace(seeds=(0,))
    runs = plan_mechanism_runs(preset, tmp_path)  # conventional, pso_pixel, then shuffled_pixel (phase 2)
    real = cluster._executor

    class Killer:
        def __init__(self, *args):
            self.executor = real(*args)

        def submit(self, fn, spec, *rest):
            job = self.executor.submit(fn, spec, *rest)
            if spec.run_id == "conventional/seed0":
                job.cancel()  # the process is killed (as scancel would on SLURM)
            return job

    monkeypatch.setattr(cluster, "_executor", Killer)
    # submitit's local cancel is a SIGINT. A shell's background job (nohup ... &) starts with SIGINT
    # ignored and its children inherit that, so the job would run on: give them the default.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(cluster.StudyJobsFailed, match=r"1 of 3 runs failed: conventional/seed0 \(job \d+, log "):
            cluster.submit_runs(runs, tmp_path, launcher="submitit_local", jobs=2)
    finally:
        signal.signal(signal.SIGINT, previous)
    monkeypatch.setattr(cluster, "_executor", real)
    lines: list[str] = []
    times = cluster.submit_runs(runs, tmp_path, launcher="submitit_local", jobs=2, log=lines.append)
    assert lines[0] == "2 of 3 runs already finished: skipped" and list(times) == ["conventional/seed0"]


class _EndedJob:
    """A job that has ended, with its result or its error (submitit's Job: done(), result(), paths)."""

    def __init__(self, job_id, result=None, error=None):
        self.job_id, self._result, self._error = job_id, result, error
        self.paths = type("Paths", (), {"stderr": f"/logs/{job_id}_0_log.err"})()

    def done(self):
        return True

    def result(self):
        if self._error is not None:
            raise self._error
        return self._result


def test_finished_runs_are_skipped_and_a_failed_job_is_raised_with_its_run_and_log(tmp_path, monkeypatch):
    from pepso_lightning.study.runner import RESULT_FILE, study_run_dir

    specs = [_spec("a"), _spec("b"), _spec("c")]
    (study_run_dir(tmp_path, "a")).mkdir(parents=True)
    (study_run_dir(tmp_path, "a") / RESULT_FILE).write_text("{}")  # a finished run
    submitted = []

    class Executor:
        def __init__(self, launcher, folder, options):
            pass

        def map_array(self, fn, phase, studies, threads):
            submitted.extend(s.run_id for s in phase)
            return [_EndedJob("7_0", ("b", 1.5)), _EndedJob("7_1", error=RuntimeError("killed"))]

    monkeypatch.setattr(cluster, "_executor", Executor)
    monkeypatch.setattr(cluster, "prepare_datasets", lambda runs: None)
    lines = []
    with pytest.raises(cluster.StudyJobsFailed, match=r"^1 of 2 runs failed: c \(job 7_1, log /logs/7_1_0_log\.err\)"):
        cluster.submit_runs(specs, tmp_path, launcher="submitit_slurm", options={}, log=lines.append)
    assert submitted == ["b", "c"]
    assert lines[0] == "1 of 3 runs already finished: skipped"


def test_the_local_executor_takes_the_time_asked_for(tmp_path):
    # parse_slurm_options turns submitit's generic timeout_min into SLURM's time (minutes).
    options = cluster.parse_slurm_options(["timeout_min=30"])
    assert cluster._executor("submitit_local", tmp_path, options).parameters["timeout_min"] == 30
    assert cluster._executor("submitit_local", tmp_path, {}).parameters["timeout_min"] == 24 * 60
