"""Hand mutations of the PSO core and the callback: each one must make the test suite fail.

Applies one mutation at a time to the source file (restored afterwards, also on Ctrl-C), runs the
PSO and callback tests, and prints "caught" or "SURVIVED" for each. A survivor is a missing test.

    python tools/mutate_core.py                  # all mutations (a few minutes on 2 cores)
    python tools/mutate_core.py "drop damping"   # only the named ones
"""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
F = "src/pepso_lightning/pso/functional.py"
S = "src/pepso_lightning/pso/swarm.py"
C = "src/pepso_lightning/pso/config.py"
CB = "src/pepso_lightning/callbacks/pso_slack.py"
SL = "src/pepso_lightning/callbacks/contract.py"

# (name, file, text, replacement): the first occurrence of text is replaced.
MUTATIONS = [
    ("swap c1 and c2", F, "personal_best - position, value=c1)", "personal_best - position, value=c2)"),
    ("swap c1 and c2 (social)", F, "global_best - position, value=c2)", "global_best - position, value=c1)"),
    ("swap r1 and r2", F, "torch.addcmul(velocity * omega, r1,", "torch.addcmul(velocity * omega, r2,"),
    ("flip sign of cognitive term", F, "r1, personal_best - position", "r1, position - personal_best"),
    ("drop inertia", F, "torch.addcmul(velocity * omega,", "torch.addcmul(velocity,"),
    ("social term always on", F, "r2 * has_global_best", "r2"),
    ("drop velocity clamp", F, "return new_velocity.clamp_(-max_velocity, max_velocity)", "return new_velocity"),
    (
        "one-sided velocity clamp",
        F,
        "return new_velocity.clamp_(-max_velocity, max_velocity)",
        "return new_velocity.clamp_(max=max_velocity)",
    ),
    ("drop position clamp", F, "new_position = unclipped.clamp(lower, upper)", "new_position = unclipped"),
    (
        "mirror flips components on a bound",
        F,
        "torch.where(new_position != unclipped,",
        "torch.where((new_position <= lower) | (new_position >= upper),",
    ),
    (
        "positions clipped in the literal reading",
        F,
        "new_position = unclipped.clamp(lower, upper) if bound_positions else unclipped",
        "new_position = unclipped.clamp(lower, upper)",
    ),
    ("mirror dropped", F, "new_velocity = torch.where(new_position != unclipped, -new_velocity, new_velocity)", "pass"),
    (
        "mirror flips every component",
        F,
        "new_velocity = torch.where(new_position != unclipped, -new_velocity, new_velocity)",
        "new_velocity = -new_velocity",
    ),
    ("unevaluated particles move", F, "moves = evaluated.unsqueeze(-1)", "moves = evaluated.unsqueeze(-1) | True"),
    ("is_finite lets inf through", F, "return (values - values) == 0", "return values == values"),
    ("pbest <= instead of <", F, "(fitness < best_fitness)", "(fitness <= best_fitness)"),
    (
        "pbest ignores finiteness",
        F,
        "improved = (is_finite(fitness) if finite is None else finite) & (fitness < best_fitness)",
        "improved = fitness < best_fitness",
    ),
    (
        "gbest <= instead of <",
        F,
        "improved = candidate_best < best_fitness",
        "improved = candidate_best <= best_fitness",
    ),
    ("gbest takes argmax", F, "torch.min(candidate_fitness, dim=0)", "torch.max(candidate_fitness, dim=0)"),
    (
        "gbest update dropped",
        S,
        """        self.global_best_fitness, self.global_best_position = functional.global_best_update(
            best_fitness, best_position, self.global_best_fitness, self.global_best_position
        )""",
        "        pass",
    ),
    (
        "gbest from old pbests",
        S,
        """        self.best_fitness[index] = best_fitness
        self.best_position[index] = best_position""",
        """        self.global_best_fitness, self.global_best_position = functional.global_best_update(
            self.best_fitness[index], self.best_position[index], self.global_best_fitness, self.global_best_position)
        self.best_fitness[index] = best_fitness
        self.best_position[index] = best_position
        best_fitness, best_position = self.best_fitness[index] * 0 + float("inf"), best_position""",
    ),
    ("nonfinite count dropped", S, "self.nonfinite_count += (~finite).sum()", "pass"),
    (
        "has-global-best always true",
        S,
        'has_global_best=self.global_best_fitness < float("inf")',
        "has_global_best=torch.tensor(True)",
    ),
    (
        "merge keeps the worst global best",
        S,
        "best = torch.argmin(fitness)  # never nan",
        "best = torch.argmax(fitness)  # never nan",
    ),
    (
        "merge skips the evaluated flags",
        S,
        'PARTICLE_FIELDS = ("position", "velocity", "best_position", "best_fitness", "evaluated")',
        'PARTICLE_FIELDS = ("position", "velocity", "best_position", "best_fitness")',
    ),
    ("drop damping", S, "self.inertia *= self.config.omega_damp", "pass"),
    ("damping by omega instead", S, "self.inertia *= self.config.omega_damp", "self.inertia *= self.config.omega"),
    ("mirror not passed", S, "velocity_mirror=cfg.velocity_mirror,", "velocity_mirror=False,"),
    (
        "max_velocity fraction of upper",
        C,
        "return self.velocity_fraction * (self.upper - self.lower)",
        "return self.velocity_fraction * self.upper",
    ),
    ("callback skips end_epoch", CB, "        swarm.end_epoch()\n", "        pass\n"),
    ("callback keeps accumulation scaling", CB, "value = value * trainer.accumulate_grad_batches", "value = value"),
    (
        "callback resume keeps old inertia",
        CB,
        "self.swarm.inertia = self.config.omega * self.config.omega_damp**self.swarm.iteration",
        "pass",
    ),
    (
        "callback resume keeps old config",
        CB,
        "        self.swarm.config = self.config\n        if not changed:",
        "        if not changed:",
    ),
    (
        "callback scores wrong particle",
        CB,
        "return batch_idx * world + trainer.global_rank, slack",
        "return (batch_idx + 1) % self.swarm.num_particles, slack",
    ),
    (
        "callback resets mid-epoch nonfinite count",
        CB,
        "if self._epoch_in_progress != trainer.current_epoch:  # a mid-epoch resume keeps its restored count",
        "if True:",
    ),
    (
        "callback slack in the batch dtype",
        SL,
        "dtype=torch.float32, copy=True)",
        "dtype=like.dtype if like is not None else torch.float32, copy=True)",
    ),
    ("callback ignores a mismatched key", SL, "    elif declared != slack_key:", "    elif False:"),
    (
        "callback history without logger",
        CB,
        'if self.history_file is None or not trainer.loggers or getattr(trainer, "fast_dev_run", False):',
        "if self.history_file is None:",
    ),
]
TESTS = [
    "tests/pso",
    "tests/callback",
    "src/pepso_lightning/pso",
    "src/pepso_lightning/callbacks/pso_slack.py",
    "src/pepso_lightning/callbacks/contract.py",
]


def main(only: list[str]) -> int:
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:warnings", *TESTS]
    bad = 0
    for name, path, old, new in MUTATIONS:
        if only and name not in only:
            continue
        file = ROOT / path
        source = file.read_text()
        if old not in source:
            print(f"NOT APPLIED  {name} (the text to mutate is gone from {path}: update this list)")
            bad += 1
            continue
        file.write_text(source.replace(old, new, 1))
        try:
            run = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=ROOT)
        finally:
            file.write_text(source)
        summary = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else run.stderr[-200:]
        caught = run.returncode != 0
        bad += not caught
        print(f"{'caught' if caught else 'SURVIVED':<12} {name}: {summary}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
