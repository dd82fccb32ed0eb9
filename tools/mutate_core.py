"""Hand mutations of the package: each one must make the tests that cover its module fail.

Applies one mutation at a time to a private copy of the working tree (a snapshot taken at the
start, in a temporary folder, imported through PYTHONPATH: the tree itself is never edited, so
other work in it goes on and a Ctrl-C leaves nothing mutated), runs that mutation's tests there and
prints one line per mutation. Only a test failure (pytest exit 1) counts as caught; a collection
error (exit 2), no test collected (5), another exit status and a timeout are reported apart and
count as not caught, as a survivor (exit 0) does. A survivor is a missing test.

    python tools/mutate_core.py                          # every mutation (long on 2 cores)
    python tools/mutate_core.py "drop damping"           # only the named ones
    python tools/mutate_core.py --module fixed_batches   # the mutations of files whose path has this
    python tools/mutate_core.py --module stats --report docs/RELIABILITY.md   # and record the results
    python tools/mutate_core.py --list                   # names, files and test selections only

Before the mutations each distinct test selection runs once unmutated (``--no-baseline`` skips it):
a selection that fails unmutated would "catch" every mutation, so its mutations are reported as
"baseline fails" instead. ``--report FILE`` writes the results into the table between the
``<!-- mutations:begin -->`` and ``<!-- mutations:end -->`` lines of FILE (rows of mutations not
run this time are kept).
"""

import argparse
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import NamedTuple

ROOT = pathlib.Path(__file__).resolve().parents[1]
F = "src/pepso_lightning/pso/functional.py"
S = "src/pepso_lightning/pso/swarm.py"
C = "src/pepso_lightning/pso/config.py"
CB = "src/pepso_lightning/callbacks/pso_slack.py"
SL = "src/pepso_lightning/callbacks/contract.py"

# (name, file, text, replacement): the first occurrence of text is replaced.
MUTATIONS = [
    # The functional core: each formula is written once there, and every path of Swarm calls it.
    ("swap c1 and c2", F, "omega=omega, c1=c1)", "omega=omega, c1=c2)"),
    (
        "swap c1 and c2 (social)",
        F,
        "c2=c2, max_velocity=max_velocity, out=base)",
        "c2=c1, max_velocity=max_velocity, out=base)",
    ),
    (
        "swap r1 and r2",
        F,
        "inertia_and_cognitive(position, velocity, personal_best, r1,",
        "inertia_and_cognitive(position, velocity, personal_best, r2,",
    ),
    ("flip sign of cognitive term", F, "personal_best - position, value=c1)", "position - personal_best, value=c1)"),
    (
        "drop inertia",
        F,
        "scaled = velocity.mul_(omega) if in_place else velocity * omega",
        "scaled = velocity.mul_(1.0) if in_place else velocity * 1.0",
    ),
    ("drop inertia (in place)", F, "velocity.mul_(omega) if in_place", "velocity.mul_(1.0) if in_place"),
    ("drop inertia (new tensor)", F, "else velocity * omega", "else velocity * 1.0"),
    ("cognitive coefficient dropped", F, "personal_best - position, value=c1)", "personal_best - position, value=1.0)"),
    (
        "social coefficient dropped",
        F,
        "torch.addcmul(base, r2, pull, value=c2, out=out)",
        "torch.addcmul(base, r2, pull, value=1.0, out=out)",
    ),
    (
        "social term always on",
        F,
        "pull = torch.addcmul(global_best, position, has_global_best, value=-1.0)",
        "pull = torch.sub(global_best, position)",
    ),
    (
        "social term away from gbest",
        F,
        "pull = torch.addcmul(global_best, position, has_global_best, value=-1.0)",
        "pull = torch.addcmul(global_best, position, has_global_best, value=1.0)",
    ),
    (
        "velocity_update keeps a placeholder global best",
        F,
        "placeholder_0 = global_best * has_global_best",
        "placeholder_0 = global_best",
    ),
    (
        "drop velocity clamp",
        F,
        "return torch.addcmul(base, r2, pull, value=c2, out=out).clamp_(-max_velocity, max_velocity)",
        "return torch.addcmul(base, r2, pull, value=c2, out=out)",
    ),
    (
        "one-sided velocity clamp",
        F,
        "return torch.addcmul(base, r2, pull, value=c2, out=out).clamp_(-max_velocity, max_velocity)",
        "return torch.addcmul(base, r2, pull, value=c2, out=out).clamp_(max=max_velocity)",
    ),
    (
        "drop position clamp",
        F,
        "new_position = torch.clamp(unclipped, lower, upper, out=position) if in_place "
        "else unclipped.clamp(lower, upper)",
        "new_position = position.copy_(unclipped) if in_place else unclipped.clone()",
    ),
    (
        "drop position clamp (in place)",
        F,
        "torch.clamp(unclipped, lower, upper, out=position) if in_place",
        "position.copy_(unclipped) if in_place",
    ),
    (
        "drop position clamp (new tensor)",
        F,
        "if in_place else unclipped.clamp(lower, upper)",
        "if in_place else unclipped.clone()",
    ),
    (
        "mirror comparison flipped",
        F,
        "clipped = torch.ne(new_position, unclipped, out=unclipped)",
        "clipped = torch.eq(new_position, unclipped, out=unclipped)",
    ),
    (
        "mirror flips components on a bound",
        F,
        "clipped = torch.ne(new_position, unclipped, out=unclipped)",
        "clipped = ((new_position <= lower) | (new_position >= upper)).to(unclipped.dtype)",
    ),
    (
        "positions clipped in the literal reading",
        F,
        "    if not bound_positions:\n        return position.add_(velocity) if in_place else position + velocity\n",
        "",
    ),
    ("mirror dropped", F, "        velocity.addcmul_(velocity, clipped, value=-2.0)", "        pass"),
    (
        "mirror flips every component",
        F,
        "velocity.addcmul_(velocity, clipped, value=-2.0)",
        "velocity.mul_(-1.0)",
    ),
    (
        "mirror zeroes the velocity",
        F,
        "velocity.addcmul_(velocity, clipped, value=-2.0)",
        "velocity.addcmul_(velocity, clipped, value=-1.0)",
    ),
    ("unevaluated particles move", F, "moves = evaluated.unsqueeze(-1)", "moves = evaluated.unsqueeze(-1) | True"),
    ("is_finite lets inf through", F, "return (values - values) == 0", "return values == values"),
    ("best on ties", F, "improved = torch.lt(score, best_fitness)", "improved = torch.le(score, best_fitness)"),
    (
        "best keeps NaN and infinities",
        F,
        "score = torch.nan_to_num(fitness, nan=_INF, posinf=_INF, neginf=_INF)",
        "score = fitness",
    ),
    (
        "best keeps -inf",
        F,
        "score = torch.nan_to_num(fitness, nan=_INF, posinf=_INF, neginf=_INF)",
        "score = torch.nan_to_num(fitness, nan=_INF, posinf=_INF)",
    ),
    (
        "best position taken where not improved",
        F,
        "torch.where(improved, position, best_position, out=best_position)",
        "torch.where(~improved, position, best_position, out=best_position)",
    ),
    (
        "best fitness takes every value",
        F,
        "torch.minimum(best_fitness, score, out=best_fitness)",
        "best_fitness.copy_(score.expand_as(best_fitness))",
    ),
    (
        "first minimum takes the maximum",
        F,
        "value, index = torch.min(fitness, dim=0)",
        "value, index = torch.max(fitness, dim=0)",
    ),
    # The Swarm's paths: what each passes to the core, and what it does around it.
    (
        "gbest update dropped",
        S,
        "        functional.keep_best(value, position, self._global_best_fitness_row, self._global_best_row)\n",
        "",
    ),
    (
        "gbest from old pbests",
        S,
        "        score, _ = functional.keep_best(fitness.reshape(-1, 1), "
        "self.position[index], best_fitness, best_position)\n"
        "        self._best_fitness_rows[index] = best_fitness\n"
        "        self._best_position_rows[index] = best_position\n"
        "        self.evaluated[index] = True\n"
        "        self.nonfinite_count += torch.eq(score, _INF).sum()  # +inf is non-finite too\n"
        "        value, position = functional.first_minimum(best_fitness, best_position)\n",
        "        old_bests = best_fitness.clone(), best_position.clone()\n"
        "        score, _ = functional.keep_best(fitness.reshape(-1, 1), "
        "self.position[index], best_fitness, best_position)\n"
        "        self._best_fitness_rows[index] = best_fitness\n"
        "        self._best_position_rows[index] = best_position\n"
        "        self.evaluated[index] = True\n"
        "        self.nonfinite_count += torch.eq(score, _INF).sum()  # +inf is non-finite too\n"
        "        value, position = functional.first_minimum(*old_bests)\n",
    ),
    (
        "nonfinite count dropped",
        S,
        "        self.nonfinite_count += torch.eq(score, _INF).sum()  # +inf is non-finite too\n"
        "        value, position",
        "        value, position",
    ),
    (
        "has-global-best always true",
        S,
        "has_global_best=self.global_best_fitness < _INF",
        "has_global_best=torch.tensor(True)",
    ),
    (
        "indexed ask draws r1 for r2",
        S,
        "            r[0],\n            r[1],\n",
        "            r[0],\n            r[0],\n",
    ),
    (
        "placeholder kept without a global best",
        S,
        "        self._global_best_row.mul_(self._social)  # the placeholder is 0 while there is no global best\n",
        "",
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
        '"best_fitness", "evaluated", "round_fitness")',
        '"best_fitness", "round_fitness")',
    ),
    ("drop damping", S, "self.inertia *= self.config.omega_damp", "pass"),
    ("damping by omega instead", S, "self.inertia *= self.config.omega_damp", "self.inertia *= self.config.omega"),
    (
        "mirror not passed",
        S,
        "velocity_mirror=cfg.velocity_mirror,\n            bound_positions=cfg.bound_positions,",
        "velocity_mirror=False,\n            bound_positions=cfg.bound_positions,",
    ),
    # The rounds (begin_round, ask_one, tell_one, end_round: one particle at a time, as PE-PSO runs).
    ("round social term with c1", S, "pull, self._social, c2=cfg.c2,", "pull, self._social, c2=cfg.c1,"),
    (
        "round velocity not clamped",
        S,
        "pull, self._social, c2=cfg.c2, max_velocity=cfg.max_velocity, out=v)",
        'pull, self._social, c2=cfg.c2, max_velocity=float("inf"), out=v)',
    ),
    (
        "round moves without the mirror",
        S,
        "velocity_mirror=mirror, bound_positions=bounded, in_place=True",
        "velocity_mirror=False, bound_positions=bounded, in_place=True",
    ),
    (
        "round moves into a new tensor",
        S,
        "velocity_mirror=mirror, bound_positions=bounded, in_place=True",
        "velocity_mirror=mirror, bound_positions=bounded, in_place=False",
    ),
    (
        "round moves unbounded",
        S,
        "velocity_mirror=mirror, bound_positions=bounded, in_place=True",
        "velocity_mirror=mirror, bound_positions=False, in_place=True",
    ),
    (
        "round cognitive term with c2",
        S,
        "self.best_position, r1, omega=self.inertia, c1=cfg.c1\n",
        "self.best_position, r1, omega=self.inertia, c1=cfg.c2\n",
    ),
    ("round moves unscored particles (base)", S, "        rnd.base.mul_(evaluated)\n", ""),
    ("round moves unscored particles (pull)", S, "rnd.pull = r2 * evaluated", "rnd.pull = r2"),
    (
        "round pulls towards 0 without a global best",
        S,
        "pull, self._social, c2=cfg.c2,",
        "pull, torch.ones_like(self._social), c2=cfg.c2,",
    ),
    (
        "round updates the personal best only",
        S,
        'rows["fitness_pairs"][particle], rows["best_pairs"][particle]',
        'rows["fitness_pairs"][particle][1:], rows["best_pairs"][particle][1:]',
    ),
    ("round fitness not recorded", S, '        rows["fitness"][particle].copy_(value)\n', ""),
    (
        "round counts untold particles as non-finite",
        S,
        "self.nonfinite_count += len(rnd.told) - functional",
        "self.nonfinite_count += self.num_particles - functional",
    ),
    ("round twice-told value not counted", S, "if particle in rnd.told:  # scored twice", "if False:  # scored twice"),
    (
        "round moved twice from the first base",
        S,
        "if not current or (needs_base and particle in rnd.dirty):",
        "if not current:",
    ),
    (
        "round ignores a state changed mid-round",
        S,
        "if not current or (needs_base and particle in rnd.dirty):",
        "if saved is None or (needs_base and particle in rnd.dirty):",
    ),
    ("round state check always passes", S, "all(map(operator.is_, saved, now))", "True"),
    ("round draws r1 for r2", S, "r1, r2 = rnd.draws.unbind(0)", "r1, r2 = rnd.draws[0], rnd.draws[0]"),
    ("round not restored", S, 'if state.get("round") is not None:', "if False:"),
    (
        "resize redraws a round's kept draws",
        S,
        "            draws[:, :n_keep, :d_keep] = self._round.draws[:, :n_keep, :d_keep]\n",
        "",
    ),
    # The whole-swarm ask() and tell() once every particle was told (the optimiser's path).
    (
        "whole ask cognitive term with c2",
        S,
        "omega=self.inertia, c1=cfg.c1, in_place=True)",
        "omega=self.inertia, c1=cfg.c2, in_place=True)",
    ),
    (
        "whole ask velocity into a new tensor",
        S,
        "omega=self.inertia, c1=cfg.c1, in_place=True)",
        "omega=self.inertia, c1=cfg.c1, in_place=False)",
    ),
    ("whole ask social term with c1", S, "gbest, r2, h, c2=cfg.c2,", "gbest, r2, h, c2=cfg.c1,"),
    (
        "whole ask draws r1 for r2",
        S,
        "functional.add_social(v, x, gbest, r2, h,",
        "functional.add_social(v, x, gbest, r1, h,",
    ),
    (
        "whole ask without the mirror",
        S,
        "velocity_mirror=mirror, bound_positions=bounded\n",
        "velocity_mirror=False, bound_positions=bounded\n",
    ),
    (
        "whole ask mutates the returned position",
        S,
        "velocity_mirror=mirror, bound_positions=bounded\n",
        "velocity_mirror=mirror, bound_positions=bounded, out=x\n",
    ),
    (
        "whole tell counts nothing",
        S,
        "        self.nonfinite_count += torch.eq(score, _INF).sum()  # +inf is non-finite too\n"
        "        if not self._all",
        "        if not self._all",
    ),
    ("whole tell global-best position not copied", S, "        self._global_best_row.copy_(position)\n", ""),
    (
        "whole tell social flag not set",
        S,
        "        torch.lt(self.global_best_fitness, _INF, out=self._social)\n        self._all_evaluated = True",
        "        self._all_evaluated = True",
    ),
    (
        "max_velocity fraction of upper",
        C,
        "return self.velocity_fraction * (self.upper - self.lower)",
        "return self.velocity_fraction * self.upper",
    ),
    ("callback skips end_epoch", CB, "        swarm.end_epoch()\n", "        pass\n"),
    ("callback keeps accumulation scaling", CB, "return value * factor if factor != 1 else value", "return value"),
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
        "particle = batch_idx * world + trainer.global_rank",
        "particle = (batch_idx + 1) % self.swarm.num_particles",
    ),
    (
        "callback reopens the round at a mid-epoch restart",
        CB,
        "if self._epoch_in_progress != trainer.current_epoch:  # a mid-epoch resume keeps its restored round",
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
    (
        "callback opens no round at the epoch start",
        CB,
        "self.swarm.begin_round()  # r1, r2 of every particle for this epoch",
        "pass  # r1, r2 of every particle for this epoch",
    ),
    ("callback DDP moved mask not set", CB, "self._moved(trainer)[particle].fill_(True)", "pass"),
    # The deferred score: told before anything reads the swarm, and before the next move.
    (
        "callback swarm read without the kept score",
        CB,
        "        self._tell_unscored()\n        return self._swarm",
        "        return self._swarm",
    ),
    (
        "callback state without the kept score",
        CB,
        "        swarm = self.swarm  # tells the kept score: a checkpoint",
        "        swarm = self._swarm  # tells the kept score: a checkpoint",
    ),
    (
        "callback raise policy defers the check",
        CB,
        "            self._tell_unscored()  # raise at the step that made the value",
        "            pass",
    ),
    (
        "callback scores with autograd",
        CB,
        "        with torch.no_grad():\n            terms = [_loss_term(",
        "        if True:\n            terms = [_loss_term(",
    ),
    (
        "callback does not close the round before the merge",
        CB,
        "        swarm.end_round()  # this rank's",
        "        pass  # this rank's",
    ),
    # The deferred tell: the kept score is the step's particle's, told once; Lightning's accumulation
    # scaling undone on "loss" alone (the only key Lightning divides). Not mutated (equivalent): the
    # batch start's `swarm = self.swarm` as `self._swarm` (every helper it calls before the move reads
    # the property, which tells the kept score), and the scaling without `automatic_optimization`
    # (Lightning refuses accumulate_grad_batches != 1 under manual optimisation).
    (
        "callback scores the batch index, not its particle",
        CB,
        "_Unscored(self._current_particle, terms,",
        "_Unscored(batch_idx, terms,",
    ),
    (
        "callback kept score never cleared",
        CB,
        "unscored, self._unscored = self._unscored, None",
        "unscored = self._unscored",
    ),
    (
        "callback accumulation factor on every fitness key",
        CB,
        'trainer.accumulate_grad_batches if key == "loss" and scale_loss else 1',
        "trainer.accumulate_grad_batches if scale_loss else 1",
    ),
    (
        "callback fitness of the first key only",
        CB,
        "                terms[0]\n                if len(terms) == 1",
        "                terms[0]\n                if True",
    ),
    (
        "callback fitness keys summed",
        CB,
        "torch.stack([t.to(terms[0].device, torch.float32) for t in terms]).mean()",
        "torch.stack([t.to(terms[0].device, torch.float32) for t in terms]).sum()",
    ),
    (
        "callback per-sample losses summed",
        CB,
        "value = value.float().mean()  # per-sample losses",
        "value = value.float().sum()  # per-sample losses",
    ),
    # The round's bookkeeping (pso/rounds.py declares it; pso/swarm.py keeps it).
    ("round move not marked dirty", S, "        rnd.dirty.add(particle)\n        return x", "        return x"),
    (
        "round told set lost in a resize",
        S,
        "told={k for k in self._round.told if k < n_new}",
        "told=set()",
    ),
    ("round told set not saved", S, '"told": sorted(self._round.told)}', '"told": []}'),
]
# The fast tests of each layer (the default suite's "-m 'not slow'" applies) and its doctests: the
# PSO maths has its own tests (the callback runs the rounds, so tests/callback would only repeat them).
PSO_TESTS = ("tests/pso", "src/pepso_lightning/pso")
CALLBACK_TESTS = ("tests/callback", CB, SL)


FB = "src/pepso_lightning/data/fixed_batches.py"
RS = "src/pepso_lightning/callbacks/random_slack.py"
SM = "src/pepso_lightning/pose/slack_modes.py"
ST = "src/pepso_lightning/study/stats.py"
EX = "src/pepso_lightning/runs/export.py"
UR = "src/pepso_lightning/pose/ursonet.py"
FC = "src/pepso_lightning/runs/from_checkpoint.py"
PR = "src/pepso_lightning/runs/predictions.py"
CV = "src/pepso_lightning/data/conventions.py"
FBASE = "src/pepso_lightning/data/formats/base.py"
FU = "src/pepso_lightning/data/formats/urso.py"
FS = "src/pepso_lightning/data/formats/speed.py"
FSP = "src/pepso_lightning/data/formats/speedplus.py"
FRD = "src/pepso_lightning/data/formats/rendered.py"
FRG = "src/pepso_lightning/data/formats/registry.py"
FINIT = "src/pepso_lightning/data/formats/__init__.py"
DM = "src/pepso_lightning/data/datamodule.py"
CLI_FIT = "src/pepso_lightning/cli/fit.py"
KPM = "src/pepso_lightning/pose/keypoint_module.py"
FI = "src/pepso_lightning/files.py"
PB = "src/pepso_lightning/data/pbr.py"
PBE = "src/pepso_lightning/data/pbr_earth.py"
PBR = "src/pepso_lightning/data/pbr_response.py"
RD = "src/pepso_lightning/data/render.py"
HM = "src/pepso_lightning/pose/heatmaps.py"
PNP = "src/pepso_lightning/pose/pnp.py"
KMET = "src/pepso_lightning/pose/keypoint_metrics.py"
PM = "src/pepso_lightning/pose/metrics.py"
SCO = "src/pepso_lightning/study/scoring.py"
DK = "src/pepso_lightning/data/keypoints.py"
KEX = "src/pepso_lightning/runs/keypoint_export.py"
BASE = "src/pepso_lightning/pose/base.py"
FAM = "src/pepso_lightning/pose/families.py"
CL = "src/pepso_lightning/study/cluster.py"
QU = "src/pepso_lightning/runs/quiet.py"
SY = "src/pepso_lightning/pose/symmetry.py"
DSE = "src/pepso_lightning/runs/demo_seeds.py"
PRD = "src/pepso_lightning/runs/predictions.py"


class Mutation(NamedTuple):
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


# Each module's mutations with the fast tests that cover it (pytest arguments; the default suite's
# "-m 'not slow'" applies, and the module itself is listed so that its doctests run too).
MODULE_GROUPS: list[tuple[tuple[str, ...], list[tuple[str, str, str, str]]]] = [
    (
        ("tests/data/test_fixed_batches.py", "tests/data/test_fixed_batch_properties.py", FB),
        [
            (
                "ranks dealt contiguous blocks",
                FB,
                "return order[self.rank :: self.num_replicas]",
                "n = len(order) // self.num_replicas\n        return order[self.rank * n : (self.rank + 1) * n]",
            ),
            (
                "batch composition ignores the seed",
                FB,
                'torch_generator(seed, "batch_composition")',
                'torch_generator(0, "batch_composition")',
            ),
            (
                "the same augmentation seeds every epoch",
                FB,
                "augmentation_seeds(self.seed, self.epoch, self._num_samples)",
                "augmentation_seeds(self.seed, 0, self._num_samples)",
            ),
            (
                "epoch order not shuffled",
                FB,
                'shuffled = torch.randperm(full, generator=torch_generator(self.seed, "epoch_order", epoch)).tolist()',
                "shuffled = list(range(full))",
            ),
            ("epoch order ignores the epoch", FB, '"epoch_order", epoch)', '"epoch_order", 0)'),
            (
                "short batch shuffled in",
                FB,
                "full = len(self.batches) - (len(self.batches[-1]) < len(self.batches[0]))",
                "full = len(self.batches)",
            ),
            ("mid-epoch skip ignored", FB, "return iter(keys[skip:])", "return iter(keys)"),
            ("full_only ignored", FB, "    if full_only:\n", "    if False:\n"),
            ("collate accepts mixed batches", FB, "if len(identities) > 1:", "if False:"),
        ],
    ),
    (
        ("tests/callback/test_random_slack.py", RS),
        [
            (
                "offset -upper instead of lower",
                RS,
                "self.lower + (self.upper - self.lower) * u[trainer.global_rank]",
                "-self.upper + (self.upper - self.lower) * u[trainer.global_rank]",
            ),
            (
                "one value for every sample of a batch",
                RS,
                "(self.upper - self.lower) * u[trainer.global_rank]",
                "(self.upper - self.lower) * u[trainer.global_rank, :1].expand(size)",
            ),
            (
                "every rank takes row 0",
                RS,
                "(self.upper - self.lower) * u[trainer.global_rank]",
                "(self.upper - self.lower) * u[0]",
            ),
            ("one row drawn for all ranks", RS, "torch.rand((trainer.world_size, size)", "torch.rand((1, size)"),
            (
                "restored state ignored",
                RS,
                'self.generator.set_state(restored["generator_state"])\n            return',
                "pass",
            ),
            (
                "slack drawn from another stream",
                RS,
                '"random_slack")\n        self.generator.manual_seed(seed)',
                '"random_slack_reseed")\n        self.generator.manual_seed(seed)',
            ),
        ],
    ),
    (
        ("tests/pose/test_slack_modes.py", "tests/pose/test_module.py", SM),
        [
            ("pixel offset on a 0-256 scale", SM, "/ 255.0", "/ 256.0"),
            ("pixel offset not clamped", SM, "return (image + shift).clamp(0.0, 1.0)", "return image + shift"),
            (
                "input mode without the head feature",
                SM,
                'SlackCoupling("input", head_input=True)',
                'SlackCoupling("input")',
            ),
            (
                "pixel offset also weights the losses",
                SM,
                'SlackCoupling("pixel_offset", offsets_images=True)',
                'SlackCoupling("pixel_offset", offsets_images=True, weights_losses=True)',
            ),
            ("mode none reads the slack", SM, 'SlackCoupling("none", reads_slack=False)', 'SlackCoupling("none")'),
        ],
    ),
    (
        ("tests/study/test_stats.py", ST),
        [
            (
                "Monte Carlo sign-flip p without its +1",
                ST,
                "return (hits + 1) / (samples + 1)",
                "return hits / samples",
            ),
            (
                "exact sign-flip counts only larger sums",
                ST,
                "if abs(sum(s * v for s, v in zip(signs, d, strict=True))) >= observed - tol",
                "if abs(sum(s * v for s, v in zip(signs, d, strict=True))) > observed + tol",
            ),
            (
                "prediction interval of the mean instead of one run",
                ST,
                "sd * math.sqrt(1 + 1 / n)",
                "sd * math.sqrt(1 / n)",
            ),
            (
                "one-sided bound at 97.5%",
                ST,
                "t_quantile(0.95, n - 1) * sd / math.sqrt(n)",
                "t_quantile(0.975, n - 1) * sd / math.sqrt(n)",
            ),
            ("holm not monotone", ST, "running = max(running, min(1.0,", "running = (min(1.0,"),
            (
                "holm multiplies by the rank",
                ST,
                "(len(p_values) - rank) * float(p_values[i])",
                "(rank + 1) * float(p_values[i])",
            ),
            (
                "sd bound at the other tail",
                ST,
                "stats.chi2.ppf(1 - confidence, n - 1)",
                "stats.chi2.ppf(confidence, n - 1)",
            ),
            (
                "sign-flip power ignores alpha",
                ST,
                "hits += sign_flip_test(d) <= alpha",
                "hits += sign_flip_test(d) <= 0.5",
            ),
        ],
    ),
    (
        ("tests/export/test_export.py", "-m", "slow or not slow", EX, UR),  # the slow ones too: the opset ends
        [
            ("decoded quaternion sign not chosen", UR, "return np.where(q[..., 3:4] < 0, -q, q)", "return q"),
            ("decoded from the smallest eigenvalue", UR, "q = vectors[..., -1]", "q = vectors[..., 0]"),
            ("opset 23 refused", EX, "MIN_OPSET, MAX_OPSET = 16, 23", "MIN_OPSET, MAX_OPSET = 16, 22"),
            ("opset 16 refused", EX, "MIN_OPSET, MAX_OPSET = 16, 23", "MIN_OPSET, MAX_OPSET = 17, 23"),
            ("opset 15 accepted", EX, "MIN_OPSET, MAX_OPSET = 16, 23", "MIN_OPSET, MAX_OPSET = 15, 23"),
            ("file of another opset written", EX, "        _check_opset(proto, opset)\n", ""),
            ("verify always runs", EX, "    if verify:\n", "    if True:\n"),
            (
                "regression scatter of the wrong outer product",
                UR,
                'scatter = torch.einsum("bi,bj->bij", orientation, orientation)',
                'scatter = torch.einsum("bi,bj->bij", orientation, orientation.flip(1))',
            ),
            ("softmax over the batch", UR, "self.kept_index).float(), dim=1)", "self.kept_index).float(), dim=0)"),
        ],
    ),
    (
        (
            "tests/predictions/test_prediction_writer.py",
            "tests/predictions/test_predictions.py::test_urso_pose_file_reads_back_with_our_reader",
            PR,
            FU,
            FSP,
        ),
        [
            (
                "errors.csv orientation and ESA columns swapped",
                PR,
                'f"{p.orientation_error_deg:.6g}", f"{p.esa_score:.6g}"',
                'f"{p.esa_score:.6g}", f"{p.orientation_error_deg:.6g}"',
            ),
            (
                "one overlay too many",
                PR,
                "min(self.overlays, len(self.predictions))",
                "min(self.overlays + 1, len(self.predictions))",
            ),
            (
                "overlays ignore lens distortion",
                PR,
                'dist = getattr(getattr(trainer.datamodule, "index", None), "dist_coeffs", None)',
                "dist = None",
            ),
            (
                "render_prediction drops the distortion",
                PR,
                "        error_lines(p),\n        dist_coeffs,\n",
                "        error_lines(p),\n        None,\n",
            ),
            (
                "no .rank<r> suffix",
                PR,
                'suffix = f".rank{trainer.global_rank}" if trainer.world_size > 1 else ""',
                'suffix = ""',
            ),
            ("auto always draws the Soyuz", PR, 'model = "soyuz" if rendered else "box"', 'model = "soyuz"'),
            (
                "errors of unlabelled images written",
                PR,
                "        if not p.sample.labelled:\n            continue",
                "        if False:\n            continue",
            ),
            (
                "URSO writer ignores y_up",
                FU,
                "rows = urso_pose_rows(positions, quaternions, y_up)\n    buffer",
                "rows = urso_pose_rows(positions, quaternions, True)\n    buffer",
            ),
            ("SPEED+ written with SPEED's key", FSP, "quaternions, speedplus=True)", "quaternions, speedplus=False)"),
        ],
    ),
    (
        (
            "tests/data/test_conventions.py",
            "tests/data/test_speed_reference.py",
            "tests/data/test_urso_reference.py",
            CV,
        ),
        [
            (
                "internal_to_speed keeps w < 0",
                CV,
                "    q = canonical_quaternion(quaternion_xyzw)\n    return np.asarray(position",
                "    q = np.asarray(quaternion_xyzw, dtype=np.float64)\n    return np.asarray(position",
            ),
            (
                "SPEED read scalar-first as scalar-last",
                CV,
                "canonical_quaternion(q[[1, 2, 3, 0]])",
                "canonical_quaternion(q)",
            ),
            ("URSO y not mirrored", CV, "t = t * np.array([1.0, -1.0, 1.0])\n", "t = t\n"),
            (
                "URSO JPL transpose missed",
                CV,
                "q = q * np.array([1.0, -1.0, 1.0, 1.0])",
                "q = q * np.array([-1.0, 1.0, -1.0, 1.0])",
            ),
            ("resize without the half-pixel shift", CV, "(k[0, 2] + 0.5) * sx - 0.5", "k[0, 2] * sx"),
            (
                "tangential distortion p1/p2 swapped",
                CV,
                "xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)",
                "xd = x * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * x * x)",
            ),
            ("k3 dropped", CV, "radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))", "radial = 1.0 + r2 * (k1 + r2 * k2)"),
            (
                "rotation matrix transposed",
                CV,
                "            2 * (x * y - z * w),\n",
                "            2 * (x * y + z * w),\n",
            ),
            ("canonical keeps w < 0", CV, "return -q if q[3] < 0 else q", "return q"),
            (
                "angle without the absolute dot product",
                CV,
                "d = abs(float(np.dot(q_a, q_b)))",
                "d = float(np.dot(q_a, q_b))",
            ),
            ("URSO fy from the full FOV", CV, "math.tan(math.radians(73.7) / 2.0)", "math.tan(math.radians(73.7))"),
        ],
    ),
    (
        ("tests/data/test_formats.py", "tests/data/test_format_properties.py", FBASE, FU, FS),
        [
            ("norm tolerance ignored", FBASE, "if abs(norm - 1.0) > conventions.UNIT_NORM_TOLERANCE:", "if False:"),
            ("depth 0 accepted", FBASE, "if not t[2] > 0:", "if t[2] < 0:"),
            # Not mutated: _check_pose's `return q / norm` (urso_to_internal and speed_to_internal
            # normalise again, so dropping it changes nothing: an equivalent mutant).
            # `abs(num("fy"))` of the width/height layout is not mutated alone: k[1, 1] = abs(k[1, 1])
            # below applies to every layout (an equivalent mutant); that line is.
            ("camera.json fy kept negative", FBASE, "    k[1, 1] = abs(k[1, 1])\n", ""),
            ("URSO rows with 4 digits", FU, 'f"{v:.9g}" for v in (*tu, *qu)', 'f"{v:.4g}" for v in (*tu, *qu)'),
            (
                "SPEED+ labels with SPEED's key",
                FS,
                "q_key = SPEED_QUATERNION_KEYS[1] if speedplus else SPEED_QUATERNION_KEYS[0]",
                "q_key = SPEED_QUATERNION_KEYS[0]",
            ),
            ("distCoeffs dropped", FS, "return k, size, _read_dist_coeffs(camera)", "return k, size, None"),
            ("SPEED+ without camera.json accepted", FS, "    if speedplus_keys:", "    if False:"),
        ],
    ),
    (
        ("tests/data/test_format_registry.py", FINIT, FRG, FRD, FU, FSP, PR),
        [
            (
                "writer ignores the datamodule's format options",
                PR,
                "given = {o.name: getattr(datamodule, o.name) for o in fmt.options if hasattr(datamodule, o.name)}",
                "given = {}",
            ),
            (
                "rendered tried after URSO",
                FINIT,
                "(RenderedFormat(), UrsoFormat(), SpeedPlusFormat(), SpeedFormat())",
                "(UrsoFormat(), RenderedFormat(), SpeedPlusFormat(), SpeedFormat())",
            ),
            (
                "SPEED tried before SPEED+",
                FINIT,
                "(RenderedFormat(), UrsoFormat(), SpeedPlusFormat(), SpeedFormat())",
                "(RenderedFormat(), UrsoFormat(), SpeedFormat(), SpeedPlusFormat())",
            ),
            ("rendered-set check skipped", FRD, "return _check_render_complete(read_urso(", "return (read_urso("),
            ("rendered detected without its generator", FRD, "return is_rendered(_read_metadata(root))", "return True"),
            ("renderer's temporary folder read", FRG, "        fmt.refuse(root)\n", "        pass\n"),
            (
                "URSO keypoint flip dropped",
                FU,
                "return conventions.URSO_FLIP if options[Y_UP.name] else None",
                "return None",
            ),
            (
                "URSO predictions named .json",
                FU,
                'prediction_file = "predictions.csv"',
                'prediction_file = "predictions.json"',
            ),
            (
                "URSO reader ignores urso_y_up",
                FU,
                "return read_urso(root, options[Y_UP.name])",
                "return read_urso(root)",
            ),
            (
                "SPEED+ reader ignores speedplus_domain",
                FSP,
                "return read_speedplus(root, options[DOMAIN.name])",
                "return read_speedplus(root)",
            ),
            ("duplicate registration accepted", FRG, "    if fmt.name in names:\n", "    if False:\n"),
            (
                "register before= ignored",
                FRG,
                "_FORMATS.insert(names.index(before) if before is not None else len(_FORMATS), fmt)",
                "_FORMATS.append(fmt)",
            ),
            ("options given by name ignored", FRG, "    values.update(given)\n", "    pass\n"),
            (
                "no-format message without the registered formats",
                FRG,
                "; the registered formats, in the order tried: {', '.join(format_names())}",
                "",
            ),
            ("unknown option accepted", FRG, "    if unknown:\n", "    if False:\n"),
        ],
    ),
    (
        ("tests/data/test_datamodule.py", "tests/data/test_speed_reference.py", DM),
        [
            (
                "auto deals a labelled test list",
                DM,
                'elif self.splitting.split == "auto" and {"train", "test"} <= given:',
                "elif False:",
            ),
            ("val ratio inverted", DM, "ratio = fr[1] / (fr[0] + fr[1])", "ratio = fr[0] / (fr[0] + fr[1])"),
            ("auto takes files without val", DM, '{"train", "val"} <= given', '"train" in given'),
            ("split parts out of file order", DM, "[samples[i] for i in sorted(v)]", "[samples[i] for i in v]"),
            ("format options unchecked", DM, "        check_format_options(self.format_options)\n", ""),
            (
                "folds leave val out",
                DM,
                'pool = splits.get("train", []) + splits.get("val", [])',
                'pool = splits.get("train", [])',
            ),
        ],
    ),
    (
        ("tests/config/test_cli.py", CLI_FIT, FC),
        [
            ("subclass errors not unwrapped", CLI_FIT, "        error = error.__cause__\n", "        break\n"),
            (
                "download failure made a plain input error",
                CLI_FIT,
                "if isinstance(cause, InputError) or not isinstance(cause, (ValueError, TypeError)):",
                "if isinstance(cause, InputError):",
            ),
            ("model class_path default dropped", CLI_FIT, 'parser.set_defaults({"model"', 'dict({"model"'),
            (
                "checkpoint's model class not inferred",
                CLI_FIT,
                "chosen = model_class_of(ckpt, hparams, configured)",
                "chosen = configured",
            ),
            ("checkpoint hyper-parameters all taken", FC, "return sorted(set(hparams) - set(init))", "return []"),
        ],
    ),
    (
        ("tests/pose/test_keypoint_module.py", KPM),
        [
            ("keypoint count unchecked", KPM, "if count != self.hp.num_keypoints:", "if False:"),
            (
                "body points count unchecked",
                KPM,
                '            self._check_count(points.shape[-2] if points.dim() >= 2 else -1, "keypoints_3d")\n',
                "",
            ),
        ],
    ),
    (
        ("tests/reliability/test_checkpoint_io.py", "tests/data/test_formats.py", FI),
        [
            (
                "failed write keeps its temp file",
                FI,
                "        tmp.unlink(missing_ok=True)\n        raise",
                "        raise",
            ),
            ("temp file mode 0o600 kept", FI, "os.fchmod(fd, 0o666 & ~umask)", "pass"),
            ("non-finite JSON numbers written", FI, "return obj if math.isfinite(obj) else None", "return obj"),
            ("stale temp files kept", FI, "            stale.unlink(missing_ok=True)", "            pass"),
        ],
    ),
    (
        ("tests/data/test_pbr.py", PB, PBE, PBR, RD),
        [
            (
                "pbr camera axes not turned",
                PB,
                "half_turn = [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]",
                "half_turn = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]",
            ),
            (
                "pbr stretch along x, not y",
                PB,
                "return np.diag([1.0, float(k[1, 1]) / float(k[0, 0]), 1.0])",
                "return np.diag([float(k[1, 1]) / float(k[0, 0]), 1.0, 1.0])",
            ),
            (
                "pbr no fy stretch",
                PB,
                "return np.diag([1.0, float(k[1, 1]) / float(k[0, 0]), 1.0])",
                "return np.eye(3)",
            ),
            (
                "pbr principal point x dropped",
                PB,
                '"principal_point_offset_x": (width / 2.0 - 0.5 - cx) / width,',
                '"principal_point_offset_x": 0.0,',
            ),
            (
                "pbr principal point y without the half pixel",
                PB,
                "(height / 2.0 - 0.5 - cy) / height",
                "(height / 2.0 - cy) / height",
            ),
            (
                "pbr sun emitter flipped",
                PB,
                "frame = _frame_with_z(-np.asarray(toward_sun_world",
                "frame = _frame_with_z(np.asarray(toward_sun_world",
            ),
            (
                "pbr per-image sun flipped",
                PB,
                "_frame_with_z(-self.world(view.sun))",
                "_frame_with_z(self.world(view.sun))",
            ),
            (
                "pbr craft not stretched",
                PB,
                "vertices = self.world(self.mesh.triangles @ r.T + np.asarray(position, dtype=np.float64))",
                "vertices = self.mesh.triangles @ r.T + np.asarray(position, dtype=np.float64)",
            ),
            (
                "pbr mask of any coverage",
                PB,
                "return self.coverage(position, quaternion) >= 0.5",
                "return self.coverage(position, quaternion) > 0",
            ),
            (
                "pbr stale stray-light bounds",
                PB,
                "        if view.boxes:\n            self.scene.parameters_changed()",
                "        if False:\n            self.scene.parameters_changed()",
            ),
            (
                "pbr sRGB clamp dropped",
                PBR,
                "encoded = srgb_encode(np.clip(signal, 0.0, 1.0))",
                "encoded = srgb_encode(signal)",
            ),
            ("pbr channels left RGB", PBR, ".astype(np.uint8)[..., ::-1])", ".astype(np.uint8))"),
            (
                "pbr sRGB without its linear toe",
                PBR,
                "return np.where(linear <= np.float32(0.0031308), low, high)",
                "return np.where(linear < np.float32(0.0), low, high)",
            ),
            (
                "pbr shot noise dropped",
                PBR,
                "variance = np.maximum(signal, 0.0) / np.float32(response.full_well) + ",
                "variance = 0.0 * signal + ",
            ),
            (
                "pbr sunlamp always in the frame",
                PB,
                "want = bool(rng.uniform() < SUNLAMP_IN_VIEW_SHARE)",
                "want = True",
            ),
            (
                "pbr eclipse allowed",
                PBE,
                "        if in_earth_shadow(position, sun, centre, ECLIPSE_MARGIN_DEG):\n            continue",
                "        if False:\n            continue",
            ),
            (
                "pbr Earth in view 90%",
                PBE,
                "want_in_view = bool(rng.uniform() < EARTH_IN_VIEW_SHARE)",
                "want_in_view = bool(rng.uniform() < 0.9)",
            ),
            (
                "pbr domain left out of the stream",
                RD,
                'seeds.seed_sequence(seed, "render_pbr_image", DOMAINS.index(domain), index)',
                'seeds.seed_sequence(seed, "render_pbr_image", 0, index)',
            ),
            ("pbr keypoints on the coarse mesh", RD, 'fine = options.renderer == "pbr"', "fine = False"),
            (
                "pbr hash without the pbr sources",
                RD,
                'names = _HASHED_MODULES + (_PBR_MODULES if renderer == "pbr" else ())',
                "names = _HASHED_MODULES",
            ),
            (
                "pbr keys in every dataset.json",
                RD,
                'if self.renderer != "opencv":\n            meta.update(',
                "if True:\n            meta.update(",
            ),
            ("pbr takes the hard variant", RD, 'if self.renderer == "pbr" and self.variant != "easy":', "if False:"),
        ],
    ),
    (
        ("tests/pose/test_heatmaps.py", HM),
        # Not mutated: the clip of the sub-pixel offset to [-0.5, 0.5] (at the peak cell the parabola's
        # vertex lies within half a cell already: an equivalent mutant, docs/RELIABILITY.md).
        [
            (
                "heatmap targets without the half-pixel shift",
                HM,
                "cells = (keypoints.float() + 0.5) / stride - 0.5",
                "cells = keypoints.float() / stride",
            ),
            (
                "heatmap sigma not squared",
                HM,
                "maps = torch.exp(-(dx2 + dy2) / (2.0 * sigma**2))",
                "maps = torch.exp(-(dx2 + dy2) / (2.0 * sigma))",
            ),
            (
                "heatmap targets of invisible keypoints",
                HM,
                "keep = visible.bool() & torch.isfinite(cells).all(dim=-1)",
                "keep = torch.isfinite(cells).all(dim=-1)",
            ),
            (
                "heatmap target x from the keypoint's v",
                HM,
                "dx2 = (xs.view(1, 1, 1, -1) - cells[..., 0, None, None]) ** 2",
                "dx2 = (xs.view(1, 1, 1, -1) - cells[..., 1, None, None]) ** 2",
            ),
            (
                "heatmap loss over invisible maps",
                HM,
                "    weight = visible.float()\n",
                "    weight = torch.ones_like(visible.float())\n",
            ),
            (
                "heatmap loss summed over the visible maps",
                HM,
                "return (per_keypoint * weight).sum(dim=1) / weight.sum(dim=1).clamp_min(1.0)",
                "return (per_keypoint * weight).sum(dim=1)",
            ),
            (
                "parabola offset sign flipped",
                HM,
                "0.5 * (left - right) / curvature",
                "0.5 * (right - left) / curvature",
            ),
            (
                "decode offset on the border",
                HM,
                "inside = (position > 0) & (position < size - 1)",
                "inside = position >= 0",
            ),
            (
                "decode rows and columns swapped",
                HM,
                "row, col = np.divmod(peak, width)",
                "col, row = np.divmod(peak, width)",
            ),
            (
                "decode parabola without the log",
                HM,
                "logs = np.log(np.maximum(maps, _LOG_FLOOR))",
                "logs = np.maximum(maps, _LOG_FLOOR)",
            ),
            (
                "symmetric loss takes the worst hypothesis",
                HM,
                "best, hypothesis = losses.min(dim=1)",
                "best, hypothesis = losses.max(dim=1)",
            ),
            (
                "symmetric loss keeps the visibility unpermuted",
                HM,
                "heatmap_loss(predicted, target[:, order], visible[:, order])",
                "heatmap_loss(predicted, target[:, order], visible)",
            ),
            (
                "symmetric loss permutes the maps, not the targets",
                HM,
                "heatmap_loss(predicted, target[:, order], visible[:, order])",
                "heatmap_loss(predicted[:, order], target, visible[:, order])",
            ),
            (
                "symmetric loss accepts the identity",
                HM,
                "if sorted(order) != list(range(count)) or order == list(range(count)):",
                "if sorted(order) != list(range(count)):",
            ),
        ],
    ),
    (
        ("tests/pose/test_symmetry.py", SY),
        [
            (
                "symmetry samples without the upside-down sub-triangles",
                SY,
                "a = np.concatenate([(i[up] + 1 / 3) / m, (i[down] + 2 / 3) / m])",
                "a = (i[up] + 1 / 3) / m",
            ),
            (
                "symmetry sampling level rounded down",
                SY,
                "np.ceil(edges / spacing_m - 1e-9)",
                "np.floor(edges / spacing_m)",
            ),
            (
                "symmetry residual of a thousandth of the samples only",
                SY,
                "for points in (moved[:: max(1, len(moved) // 1000)], moved):",
                "for points in (moved[:: max(1, len(moved) // 1000)],):",
            ),
            ("symmetry half turns only", SY, "for n in range(2, max_order + 1)", "for n in range(2, 3)"),
            ("symmetry centre without the vertex sum's third", SY, "/ (3.0 * total)", "/ total"),
            (
                "symmetry keypoints mapped to one accepted",
                SY,
                "if bijective and worst <= tolerance",
                "if worst <= tolerance",
            ),
            ("symmetry keypoint tolerance ignored", SY, "if bijective and worst <= tolerance", "if bijective"),
            (
                "equivalent pose without the centre's shift",
                SY,
                " + rotation @ (self.centre - self.rotation @ self.centre), turned",
                ", turned",
            ),
            (
                "equivalent pose turned on the camera's side",
                SY,
                "turned = rotation @ self.rotation",
                "turned = self.rotation @ rotation",
            ),
            ("declared turn may be a reflection", SY, "np.diag([1.0, 1.0, flip])", "np.eye(3)"),
            (
                "declared turn inverted",
                SY,
                "rotation = vt.T @ np.diag([1.0, 1.0, flip]) @ u.T",
                "rotation = u @ np.diag([1.0, 1.0, flip]) @ vt",
            ),
            ("declared turn's axis sign not chosen", SY, "return angle, axis * sign", "return angle, axis"),
            ("declared turn's tolerance ignored", SY, "if residual > tolerance_m:", "if False:"),
            ("declared identity accepted", SY, "if order == list(range(len(keypoints))):", "if False:"),
        ],
    ),
    (
        ("tests/pose/test_pnp.py", PNP),
        # Not mutated: solvePnPRefineLM's return value dropped (OpenCV refines rvec and tvec in place).
        [
            (
                "pnp confidence threshold strict",
                PNP,
                "keep = (confidence >= settings.min_confidence)",
                "keep = (confidence > settings.min_confidence)",
            ),
            (
                "pnp non-finite keypoints kept",
                PNP,
                "keep = (confidence >= settings.min_confidence) & np.isfinite(points_2d).all(axis=1)",
                "keep = confidence >= settings.min_confidence",
            ),
            (
                "pnp one keypoint fewer accepted",
                PNP,
                "    if kept < settings.min_keypoints:\n",
                "    if kept < settings.min_keypoints - 1:\n",
            ),
            (
                "pnp distortion dropped",
                PNP,
                "dist = None if dist_coeffs is None else np.asarray(dist_coeffs, dtype=np.float64).reshape(-1)",
                "dist = None",
            ),
            (
                "pnp Levenberg-Marquardt stopped after one step",
                PNP,
                "settings.refine_iterations, float(np.finfo(float).eps))",
                "1, float(np.finfo(float).eps))",
            ),
            (
                "pnp refined on every point, outliers too",
                PNP,
                "cv2.solvePnPRefineLM(object_points[inliers], image_points[inliers], k,",
                "cv2.solvePnPRefineLM(object_points, image_points, k,",
            ),
            ("pnp inlier count unchecked", PNP, "    if len(inliers) < settings.min_keypoints:\n", "    if False:\n"),
            (
                "pnp fallback threshold never tried",
                PNP,
                "        thresholds.append(float(settings.fallback_reprojection_px))\n",
                "        pass\n",
            ),
            (
                "pnp first threshold's too few inliers accepted as a pose",
                PNP,
                "if ok and inliers is not None and len(inliers) >= settings.min_keypoints:",
                "if ok and inliers is not None:",
            ),
            (
                "pnp pose credited to the first threshold",
                PNP,
                ', True, len(inliers), "", threshold)',
                ', True, len(inliers), "", settings.reprojection_px)',
            ),
            (
                "pnp fallback as tight as the first threshold accepted",
                PNP,
                "and fallback > first_px",
                "and fallback >= first_px",
            ),
            (
                "pnp pose behind the camera accepted",
                PNP,
                "    if not np.isfinite(position).all() or position[2] <= 0:\n",
                "    if not np.isfinite(position).all():\n",
            ),
            (
                "pnp quaternion of the full angle",
                PNP,
                "r / angle * math.sin(angle / 2.0)",
                "r / angle * math.sin(angle)",
            ),
            (
                "pnp quaternion sign not chosen",
                PNP,
                "    return -q if q[3] < 0 else q\n\n\ndef _not_found",
                "    return q\n\n\ndef _not_found",
            ),
            (
                "pnp batch takes the first frame's camera",
                PNP,
                "return [value] * batch if value.ndim == frame_ndim else list(value)",
                "return [value] * batch if value.ndim == frame_ndim else [value[0]] * batch",
            ),
        ],
    ),
    (
        ("tests/pose/test_keypoint_module.py", KPM),
        [
            ("symmetric model trained on the plain loss", KPM, "        if logits is None:\n", "        if True:\n"),
            (
                "hypothesis head's loss unweighted",
                KPM,
                "per_sample + self.hp.hypothesis_weight * head",
                "per_sample + head",
            ),
            (
                "decoded keypoints kept in the maps' order",
                KPM,
                "        if hypothesis is not None:\n",
                "        if False:\n",
            ),
            (
                "hypothesis chosen by the smallest logit",
                KPM,
                "logits.detach().argmax(dim=1)",
                "logits.detach().argmin(dim=1)",
            ),
            (
                "keypoints put back by the inverse order",
                KPM,
                "ordered_keypoints[b, order], ordered_confidence[b, order] = keypoints[b], confidence[b]",
                "ordered_keypoints[b], ordered_confidence[b] = keypoints[b, order], confidence[b, order]",
            ),
            (
                "symmetric model exported without its head",
                KPM,
                "        if len(self.hypothesis_orders) > 1:\n            raise InputError(",
                "        if False:\n            raise InputError(",
            ),
            (
                "keypoint pose metrics of frames without a pose",
                KPM,
                'position_pred=pose["position"][found],\n            position_true=batch["position"][found],',
                'position_pred=torch.nan_to_num(pose["position"]),\n            position_true=batch["position"],',
            ),
            (
                "keypoint RANSAC threshold not passed on",
                KPM,
                'a["min_keypoints"],\n        a["pnp_reprojection_px"],',
                'a["min_keypoints"],',
            ),
            (
                "keypoint fallback RANSAC threshold not passed on",
                KPM,
                "fallback_reprojection_px=None if fallback is None else float(fallback),",
                "fallback_reprojection_px=None,",
            ),
            (
                "keypoint targets of the default sigma",
                KPM,
                "self.hp.heatmap_stride, self.hp.heatmap_sigma\n",
                "self.hp.heatmap_stride, 2.0\n",
            ),
            (
                "keypoint body points not remembered",
                KPM,
                "                self.keypoints_3d.copy_(points[0].to(self.keypoints_3d.device))\n",
                "                pass\n",
            ),
            (
                "keypoint metrics without the distortion",
                KPM,
                'self._body_points(batch), batch.get("dist_coeffs"), hypothesis\n',
                "self._body_points(batch), None, hypothesis\n",
            ),
            (
                "keypoint loss not weighted by the slack",
                KPM,
                "loss = weighted_mean(per_sample, self.slack_coupling.loss_weights(slack, self.hp.slack_temperature))",
                "loss = per_sample.mean()",
            ),
            (
                "keypoint export metadata's reprojection default",
                KPM,
                '"pnp_reprojection_px": repr(float(hp.pnp_reprojection_px)),',
                '"pnp_reprojection_px": repr(8.0),',
            ),
        ],
    ),
    (
        ("tests/pose/test_metrics.py", "tests/pose/test_scoring_rules.py", PM, KMET),
        [
            (
                "keypoint error of invisible keypoints",
                KMET,
                "    return errors[visible.bool()]\n",
                "    return errors.flatten()\n",
            ),
            (
                "keypoint error squared",
                KMET,
                "errors = (keypoints_pred.double() - keypoints_true.double()).norm(dim=-1)",
                "errors = (keypoints_pred.double() - keypoints_true.double()).pow(2).sum(dim=-1)",
            ),
            (
                "pose found rate of the frames without",
                KMET,
                "self._accumulate(found.bool().double())",
                "self._accumulate((~found.bool()).double())",
            ),
            (
                "spec2021 position threshold inclusive",
                PM,
                "torch.where(position_term < SPEED_PLUS_POSITION_THRESHOLD, 0.0, position_term)",
                "torch.where(position_term <= SPEED_PLUS_POSITION_THRESHOLD, 0.0, position_term)",
            ),
            (
                "spec2021 orientation threshold compared in radians",
                PM,
                "orientation_error_deg < SPEED_PLUS_ORIENTATION_THRESHOLD_DEG, 0.0, orientation_term",
                "orientation_term < SPEED_PLUS_ORIENTATION_THRESHOLD_DEG, 0.0, orientation_term",
            ),
            (
                "joint rule with OR",
                PM,
                ") & (\n            position_term < SPEEDPLUS_JOINT_POSITION_THRESHOLD",
                ") | (\n            position_term < SPEEDPLUS_JOINT_POSITION_THRESHOLD",
            ),
            (
                "joint rule on the absolute position error",
                PM,
                "            position_term < SPEEDPLUS_JOINT_POSITION_THRESHOLD\n",
                "            position_error_m < SPEEDPLUS_JOINT_POSITION_THRESHOLD\n",
            ),
            (
                "score relative to the predicted distance",
                PM,
                "        position_true.norm(dim=-1),\n",
                "        position_pred.norm(dim=-1),\n",
            ),
            (
                "flip threshold compared in radians",
                PM,
                "quaternion_true) > threshold_deg).to(",
                "quaternion_true) > math.radians(threshold_deg)).to(",
            ),
            (
                "flip counted below the threshold",
                PM,
                "quaternion_true) > threshold_deg).to(",
                "quaternion_true) < threshold_deg).to(",
            ),
            (
                "flip rate ignores its threshold",
                PM,
                "orientation_flipped(q_pred, q_true, self.threshold_deg)",
                "orientation_flipped(q_pred, q_true)",
            ),
            (
                "score orientation term in degrees",
                PM,
                "orientation_term = torch.deg2rad(orientation_error_deg)",
                "orientation_term = orientation_error_deg",
            ),
            (
                "paper Eq. 11 without the w >= 0 sign",
                PM,
                "q_pred = canonical_quaternion(normalize_quaternion(quaternion_pred))",
                "q_pred = normalize_quaternion(quaternion_pred)",
            ),
            (
                "paper Eq. 11 sign_invariant ignored",
                PM,
                "distance = torch.minimum(distance, (q_pred + q_true).norm(dim=-1))",
                "distance = distance",
            ),
        ],
    ),
    (
        ("tests/study/test_study_score.py", SCO),
        [
            (
                "study score keys of the val stage",
                SCO,
                'def score_keys(score: str | None, stage: str = "test")',
                'def score_keys(score: str | None, stage: str = "val")',
            ),
            ("study score labels swapped", SCO, '"spec2019": "SPEC2019 score",', '"spec2019": "SPEC2021 score",'),
            (
                "study score override under another key",
                SCO,
                'f"model.score={check_score_rule(score)}"',
                'f"score={check_score_rule(score)}"',
            ),
            ("study score unchecked", SCO, '        check_score_rule(score, "score")\n', "        pass\n"),
        ],
    ),
    (
        ("tests/data/test_keypoints.py", DK),
        [
            ("keypoints inside without the half pixel", DK, "(uv[:, 0] >= -0.5)", "(uv[:, 0] >= 0)"),
            ("keypoints right edge inside", DK, "(uv[:, 0] < size[0] - 0.5)", "(uv[:, 0] <= size[0] - 0.5)"),
            ("keypoints height from the width", DK, "(uv[:, 1] < size[1] - 0.5)", "(uv[:, 1] < size[0] - 0.5)"),
            (
                "baseline [3, K] points not transposed",
                DK,
                "        points = points.T  # the baseline's [3, K]\n",
                "        pass\n",
            ),
            (
                "keypoint behind the camera visible",
                DK,
                "visible = (points_cam[:, 2] > 0) & inside_image(uv, size)",
                "visible = inside_image(uv, size)",
            ),
            (
                "keypoint hidden by its own face",
                DK,
                "(t > 1e-9) & (t < 1.0 - tolerance)",
                "(t > 1e-9) & (t < 1.0 + tolerance)",
            ),
            ("ray-triangle test outside the triangle", DK, "(a + b <= 1)", "(a + b <= 2)"),
            (
                "occluding mesh not moved to the pose",
                DK,
                "triangles = mesh.triangles @ r.T + np.asarray(position, dtype=np.float64)",
                "triangles = mesh.triangles @ r.T",
            ),
            (
                "keypoints_3d.csv not mirrored",
                DK,
                "file_points = file_to_internal(points_internal, formats.UrsoFormat.name)",
                "file_points = np.asarray(points_internal)",
            ),
            ("tango3Dpoints key not preferred", DK, "    if TANGO_MAT_KEY in arrays:\n", "    if False:\n"),
            (
                "keypoint csv columns by position",
                DK,
                'cols = [header.index(c) for c in ("x", "y", "z")]',
                "cols = [0, 1, 2]",
            ),
            (
                "declared name pairs traded one way only",
                DK,
                "order[names.index(a)], order[names.index(b)] = names.index(b), names.index(a)",
                "order[names.index(a)] = names.index(b)",
            ),
            (
                "declared permutation unchecked",
                DK,
                "    if sorted(order) != list(range(len(names))):\n",
                "    if False:\n",
            ),
            (
                "rendered visibility read inverted",
                DK,
                "(values[:, :2], values[:, 2] > 0.5)",
                "(values[:, :2], values[:, 2] < 0.5)",
            ),
            (
                "rendered keypoints read as v, u",
                DK,
                "(values[:, :2], values[:, 2] > 0.5)",
                "(values[:, 1::-1], values[:, 2] > 0.5)",
            ),
            ("rendered visibility written inverted", DK, "str(int(bool(vis)))", "str(int(not vis))"),
        ],
    ),
    (
        ("tests/export/test_keypoint_export.py", KEX),
        [
            ("onnx estimator's min_keypoints fixed", KEX, 'int(meta["min_keypoints"])', "6"),
            ("onnx estimator's stride fixed", KEX, 'self.stride = int(meta["heatmap_stride"])', "self.stride = 4"),
            (
                "onnx estimator drops the distortion",
                KEX,
                "camera_matrix, dist_coeffs, confidence, self.settings)",
                "camera_matrix, None, confidence, self.settings)",
            ),
            (
                "onnx estimator ignores the confidences",
                KEX,
                "dist_coeffs, confidence, self.settings)",
                "dist_coeffs, None, self.settings)",
            ),
            (
                "onnx estimator takes any model",
                KEX,
                '    if meta.get("model") != "KeypointPoseNet":\n',
                "    if False:\n",
            ),
        ],
    ),
    (
        ("tests/config/test_from_checkpoint.py", FC),
        [
            (
                "checkpoint data over the given values",
                FC,
                "if name in saved and _plain(given.get(name, default)) == _plain(default):",
                "if name in saved:",
            ),
            ("checkpoint data not taken", FC, "            chosen[name] = saved[name]\n", "            pass\n"),
            (
                "checkpoint's synthetic set named beside a folder",
                FC,
                '        and not (name.startswith("synthetic_") and chosen.get("data_dir") is not None)\n',
                "",
            ),
            (
                "checkpoint tuples unlike lists",
                FC,
                "    if isinstance(value, (list, tuple)):\n",
                "    if isinstance(value, list):\n",
            ),
            ("checkpoint's recorded class ignored", FC, '    if "_class_path" in hparams:\n', "    if False:\n"),
            (
                "checkpoint's configured class unchecked",
                FC,
                "if configured is not None and not _not_taken(_import_class(configured), keys):",
                "if configured is not None:",
            ),
            (
                "checkpoint of several families takes the first",
                FC,
                "    if len(fitting) == 1:\n",
                "    if len(fitting) >= 1:\n",
            ),
        ],
    ),
    (
        (
            "tests/data/test_datamodule.py",
            "tests/data/test_speed_reference.py",
            "tests/data/test_datamodule_worlds.py",
            DM,
        ),
        [
            ("auto val share of all three fractions", DM, "ratio = fr[1] / (fr[0] + fr[1])", "ratio = fr[1]"),
            ("auto drops the folder's test list", DM, '            splits["test"] = list(index.splits["test"])\n', ""),
            (
                "auto draws a test part from train",
                DM,
                "(1.0 - ratio, ratio, 0.0))",
                "(1.0 - ratio - fr[2], ratio, fr[2]))",
            ),
            (
                "random split without its one val sample",
                DM,
                "n_val = max(int(fractions[1] > 0), int(round(fractions[1] * n)))",
                "n_val = int(round(fractions[1] * n))",
            ),
            (
                "domain test sets of three images",
                DM,
                'count = max(3, len(self.dataset("test")))',
                "count = 3",
            ),
            (
                "domain test sets of the training domain",
                DM,
                '"n": count, "domain": domain}',
                '"n": count}',
            ),
            (
                "domain test sets served beside a folder",
                DM,
                "domains = self.synthetic_set.test_domains if self.data_dir is None else ()",
                "domains = self.synthetic_set.test_domains",
            ),
            (
                "domain test sets take the training set's occlusion flags",
                DM,
                "visibility = read_rendered_visibility(root / KEYPOINTS_2D_FILE, len(self.keypoint_names))",
                "pass",
            ),
            (
                "domain test sets augmented",
                DM,
                "index.samples, key, augment=False,",
                "index.samples, key, augment=True,",
            ),
        ],
    ),
    (
        ("tests/pose/test_module.py", "tests/pose/test_train_logging.py", BASE),
        [
            (
                "epoch means not weighted by batch size",
                BASE,
                "self.total += values.double() * weight",
                "self.total += values.double()",
            ),
            (
                "training returns every loss with its graph",
                BASE,
                'return {name: value if name == "loss" else value.detach() for name, value in losses.items()}',
                "return dict(losses)",
            ),
            (
                "training reads the slack as evaluation does",
                BASE,
                'losses, outputs = self.compute_step(batch, self.batch_slack(batch, "train"))',
                'losses, outputs = self.compute_step(batch, self.batch_slack(batch, "val"))',
            ),
            ("training loss means not reset", BASE, "            self.train_losses.reset()\n", "            pass\n"),
            (
                "slack key declared without reading one",
                BASE,
                "return self.hp.slack_key if self.slack_coupling.reads_slack else None",
                "return self.hp.slack_key",
            ),
        ],
    ),
    (
        ("tests/families", FAM),
        [
            ("family name taken twice", FAM, "    if known is not None and known is not model:\n", "    if False:\n"),
            (
                "family registered again refused",
                FAM,
                "    if known is not None and known is not model:\n",
                "    if known is not None:\n",
            ),
            ("default family unregistered", FAM, "    if name == DEFAULT_FAMILY:\n", "    if False:\n"),
            (
                "family class path always its module's",
                FAM,
                "if getattr(importlib.import_module(package), model.__name__, None) is model:",
                "if False:",
            ),
        ],
    ),
    (
        ("tests/data/test_format_registry.py", FRG),
        [
            (
                "older option keywords ignored",
                FRG,
                "if o.alias is not None and o.alias in aliased})",
                "if False})",
            ),
            (
                "formats' differing options accepted",
                FRG,
                "            if theirs is not None and theirs != option:\n",
                "            if False:\n",
            ),
            ("unregistered format stays", FRG, "    _FORMATS.remove(fmt)\n", "    pass\n"),
            ("foreign index format accepted", FRG, "    if index.format not in format_names():\n", "    if False:\n"),
            (
                "detection takes the last format",
                FRG,
                "    for fmt in _FORMATS:\n        if fmt.detect(root):",
                "    for fmt in reversed(_FORMATS):\n        if fmt.detect(root):",
            ),
        ],
    ),
    (
        ("tests/study/test_cluster.py", CL),
        [
            (
                "phases ignore what a run reads",
                CL,
                "level[spec.run_id] = 1 + max((level[a] for a in spec.after if a in ids), default=-1)",
                "level[spec.run_id] = 0",
            ),
            (
                "slurm generic names not translated",
                CL,
                "return {_GENERIC.get(k, k): v for k, v in options.items()}",
                "return dict(options)",
            ),
            (
                "slurm dependency afterany",
                CL,
                'options["dependency"] = "afterok:"',
                'options["dependency"] = "afterany:"',
            ),
            (
                "local executor ignores the time",
                CL,
                'timeout_min=int(options.get("time", 24 * 60))',
                'timeout_min=int(options.get("timeout_min", 24 * 60))',
            ),
            (
                "unknown slurm parameters accepted",
                CL,
                "    if unknown:\n        expected = (",
                "    if False:\n        expected = (",
            ),
            (
                "finished runs submitted again",
                CL,
                "todo = [s for s in runs if not is_finished(s, study)]",
                "todo = list(runs)",
            ),
            (
                "failed jobs not raised",
                CL,
                "    if failures:\n        raise StudyJobsFailed(",
                "    if False:\n        raise StudyJobsFailed(",
            ),
        ],
    ),
    (
        ("tests/config/test_quiet.py", QU),
        [
            (
                "Lightning's tips kept",
                QU,
                "return not str(record.getMessage()).startswith(LIGHTNING_TIP)",
                "return True",
            ),
            (
                "every record but the tips dropped",
                QU,
                "return not str(record.getMessage()).startswith(LIGHTNING_TIP)",
                "return str(record.getMessage()).startswith(LIGHTNING_TIP)",
            ),
            (
                "eval-mode warning silenced for any model",
                QU,
                'if hparams is not None and hparams.get("freeze_bn"):',
                "if True:",
            ),
            (
                "intended eval-mode warning kept",
                QU,
                'if hparams is not None and hparams.get("freeze_bn"):',
                "if False:",
            ),
            ("tip filters left on the loggers", QU, "            logger.removeFilter(drop)\n", "            pass\n"),
        ],
    ),
    (
        ("tests/data/test_pbr.py", PB, PBE, PBR, RD),
        [
            (
                "pbr 8-bit values truncated",
                PBR,
                "(encoded * np.float32(255.0) + np.float32(0.5))",
                "(encoded * np.float32(255.0))",
            ),
            (
                "pbr black level dropped",
                PBR,
                "np.float32(response.exposure) + np.float32(response.black_level)",
                "np.float32(response.exposure)",
            ),
            (
                "pbr Earth hit behind the camera",
                PBE,
                "return np.where((disc >= 0) & (t > 0), t, np.inf)",
                "return np.where(disc >= 0, t, np.inf)",
            ),
        ],
    ),
    (
        ("tests/data/test_keypoints.py", "tests/data/test_render.py", DK, RD),
        [
            (
                "keypoint rims back on the wings' plane",
                DK,
                "math.cos(math.radians(72.0)), math.sin(math.radians(72.0))",
                "math.cos(math.radians(0.0)), math.sin(math.radians(0.0))",
            ),
            (
                "keypoint rims a facet off",
                DK,
                "math.cos(math.radians(72.0)), math.sin(math.radians(72.0))",
                "math.cos(math.radians(80.0)), math.sin(math.radians(80.0))",
            ),
            (
                "ensure_dataset renders again under the lock without looking",
                RD,
                "        reason = _reason_to_render(out_dir, options)\n"
                "        if reason is None:\n            return out_dir\n",
                '        reason = "mutated"\n',
            ),
        ],
    ),
    (
        ("tests/config/test_demo_seeds.py", DSE),
        [
            ("demo seeds population SD", DSE, "statistics.stdev(values)", "statistics.pstdev(values)"),
            (
                "demo seeds any results.json finished",
                DSE,
                "== _without_progress(recorded_config(cfg)) else None",
                "is not None else None",
            ),
            (
                "demo seeds progress counts",
                DSE,
                'return {k: v for k, v in config.items() if k != "progress"}',
                "return dict(config)",
            ),
            ("demo seeds all under one key", DSE, "summaries[int(seed)] = summary", "summaries[0] = summary"),
        ],
    ),
    (
        ("tests/predictions/test_prediction_writer.py", "tests/pose/test_keypoint_module.py", PRD),
        [
            (
                "errors.csv hypothesis column always",
                PRD,
                "with_hypothesis = any(p.hypothesis is not None for p in predictions)",
                "with_hypothesis = True",
            ),
            (
                "errors.csv hypothesis column never",
                PRD,
                "with_hypothesis = any(p.hypothesis is not None for p in predictions)",
                "with_hypothesis = False",
            ),
        ],
    ),
]

# Names go into a Markdown table: no "|" in them.
MUTATION_LIST: list[Mutation] = [Mutation(*m, CALLBACK_TESTS if m[1] in (CB, SL) else PSO_TESTS) for m in MUTATIONS] + [
    Mutation(*m, tests) for tests, group in MODULE_GROUPS for m in group
]

RESULT_CAUGHT = "caught"
REPORT_BEGIN, REPORT_END = "<!-- mutations:begin -->", "<!-- mutations:end -->"
IGNORED = shutil.ignore_patterns(".git", ".mypy_cache", ".ruff_cache", "build", "*.egg-info", "__pycache__", ".venv*")


def snapshot(into: pathlib.Path) -> pathlib.Path:
    """A copy of the working tree to mutate (the files as they are now, committed or not)."""
    copy = into / "tree"
    shutil.copytree(ROOT, copy, ignore=IGNORED, symlinks=True)
    return copy


def run_tests(tree: pathlib.Path, tests: tuple[str, ...], timeout: float) -> tuple[str, str, float]:
    """(result, pytest's last line, seconds) of the tests in ``tree``; a timeout kills the whole group."""
    env = {**os.environ, "PYTHONPATH": str(tree / "src"), "OMP_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    # Not `-p no:warnings`: it unregisters the filterwarnings marker, which --strict-markers then refuses
    # (the selection fails to collect). `-x` stops at the first failure; a collection error counts as
    # one for `-x` (exit 1), so the outcome is read from pytest's summary, not only its exit status.
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
    start = time.monotonic()
    proc = subprocess.Popen(
        command, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return f"TIMEOUT ({timeout:.0f} s)", "", time.monotonic() - start
    seconds = time.monotonic() - start
    lines = [line for line in out.strip().splitlines() if line.strip()]
    last = lines[-1] if lines else ""
    return outcome(proc.returncode, out, last), last, seconds


def outcome(returncode: int, output: str, last: str) -> str:
    """What a test run says of a mutation: caught only when a test failed (``N failed`` in pytest's
    summary, exit 1) and nothing failed to collect; a collection or setup error (``ERROR collecting``,
    ``N error``), no test, a survivor or another status are reported apart.

    >>> outcome(1, "ERROR collecting broken.py", "1 error in 0.1s"), outcome(1, "", "1 failed, 3 passed in 2s")
    ('collection error (exit 1)', 'caught')
    """
    import re

    collection = "ERROR collecting" in output or "error during collection" in output
    if returncode == 1 and re.search(r"\b\d+ failed\b", last) and not collection:
        return RESULT_CAUGHT
    if returncode in (1, 2) and (collection or re.search(r"\b\d+ errors?\b", last)):
        return f"collection error (exit {returncode})" if collection else f"setup error (exit {returncode})"
    return {0: "SURVIVED", 5: "no tests (exit 5)"}.get(returncode, f"exit {returncode}")


def check_imports_copy(tree: pathlib.Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree / "src")}
    where = subprocess.run(
        [sys.executable, "-c", "import pepso_lightning; print(pepso_lightning.__file__)"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not pathlib.Path(where).is_relative_to(tree):
        raise SystemExit(f"the copy is not what python imports ({where}); the mutations would test the tree")


def write_report(path: pathlib.Path, rows: dict[str, tuple[str, ...]]) -> None:
    """The table between the report markers of ``path``: rows of this run replace those of the same name."""
    text = path.read_text()
    if REPORT_BEGIN not in text or REPORT_END not in text:
        raise SystemExit(f"{path}: no {REPORT_BEGIN} ... {REPORT_END} lines to write the table between")
    head, rest = text.split(REPORT_BEGIN, 1)
    body, tail = rest.split(REPORT_END, 1)
    kept: dict[str, str] = {}
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) == 5:
            kept[cells[0].strip("`")] = line
    for name, (file, tests, result, summary) in rows.items():
        kept[name] = f"| `{name}` | `{file}` | {tests} | {result} | {summary} |"
    order = {m.name: i for i, m in enumerate(MUTATION_LIST)}
    lines = [kept[n] for n in sorted((n for n in kept if n in order), key=order.__getitem__)]  # removed ones dropped
    table = "\n| mutation | file | tests | result | pytest's last line |\n| --- | --- | --- | --- | --- |\n"
    path.write_text(head + REPORT_BEGIN + table + "\n".join(lines) + "\n" + REPORT_END + tail)


def _short(tests: tuple[str, ...]) -> str:
    """The test selection in a table cell (the module's own doctests, always run, left out)."""
    return " ".join(f"`{t.removeprefix('tests/')}`" for t in tests if not t.startswith("src/"))


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="only the mutations of these names")
    parser.add_argument("--module", action="append", default=[], help="only mutations of files whose path has this")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per test run (default 600)")
    parser.add_argument("--report", type=pathlib.Path, help="write the results into this file's mutation table")
    parser.add_argument("--no-baseline", action="store_true", help="skip the unmutated run of each test selection")
    parser.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = parser.parse_args(argv)
    chosen = [
        m
        for m in MUTATION_LIST
        if (not args.names or m.name in args.names) and (not args.module or any(s in m.path for s in args.module))
    ]
    unknown = set(args.names) - {m.name for m in MUTATION_LIST}
    if unknown:
        parser.error(f"no mutation named {sorted(unknown)}")
    if args.list:
        for m in chosen:
            print(f"{m.name:<52} {m.path:<48} {' '.join(m.tests)}")
        return 0
    bad = 0
    rows: dict[str, tuple[str, ...]] = {}
    with tempfile.TemporaryDirectory(prefix="mutate-") as temp:
        tree = snapshot(pathlib.Path(temp))
        check_imports_copy(tree)
        baseline: dict[tuple[str, ...], str] = {}
        for tests in dict.fromkeys(m.tests for m in chosen):
            if args.no_baseline:
                baseline[tests] = "SURVIVED"
                continue
            result, last, seconds = run_tests(tree, tests, args.timeout)
            baseline[tests] = result
            shown = "passes" if result == "SURVIVED" else result
            print(f"{'baseline':<12} {' '.join(tests)}: {shown}, {last} ({seconds:.0f} s)", flush=True)
        for m in chosen:
            file = tree / m.path
            source = file.read_text()
            if source.count(m.old) == 0:
                result, last, seconds = "NOT APPLIED", f"the text to mutate is gone from {m.path}", 0.0
            elif baseline[m.tests] != "SURVIVED":  # the unmutated tests already fail (or time out)
                result, last, seconds = "baseline fails", baseline[m.tests], 0.0
            else:
                file.write_text(source.replace(m.old, m.new, 1))
                try:
                    result, last, seconds = run_tests(tree, m.tests, args.timeout)
                finally:
                    file.write_text(source)
            bad += result != RESULT_CAUGHT
            print(f"{result:<12} {m.name}: {last} ({seconds:.0f} s)", flush=True)
            rows[m.name] = (
                m.path.removeprefix("src/pepso_lightning/"),
                _short(m.tests),
                result,
                last.replace("|", "/"),
            )
    if args.report:
        write_report(args.report, rows)
    caught = sum(r[2] == RESULT_CAUGHT for r in rows.values())
    print(f"{caught} of {len(rows)} mutations caught", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
