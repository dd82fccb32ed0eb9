"""Pure PSO update functions on tensors (no state, no Lightning, no host-device synchronisation).

Every function works on a batch of particles: positions are ``[m, d]``, fitness values ``[m]``.
Branching on tensor values is written with :func:`torch.where` so that nothing waits for the device.
"""

from __future__ import annotations

import torch
from torch import Tensor


def is_finite(values: Tensor) -> Tensor:
    """``torch.isfinite`` in two kernels instead of four: ``x - x`` is 0 for a finite x, NaN otherwise.

    >>> is_finite(torch.tensor([1.0, float("nan"), float("inf"), -float("inf"), 3e38]))
    tensor([ True, False, False, False,  True])
    """
    return (values - values) == 0


def velocity_update(
    position: Tensor,
    velocity: Tensor,
    personal_best: Tensor,
    global_best: Tensor,
    r1: Tensor,
    r2: Tensor,
    *,
    omega: float,
    c1: float,
    c2: float,
    max_velocity: float,
    has_global_best: Tensor,
) -> Tensor:
    """Eq. 7 then the clamp of Eq. 8.

    ``v' = w v + c1 r1 (pbest - x) + c2 r2 (gbest - x)``, clamped to ``[-max_velocity, max_velocity]``.
    The social term is dropped while no finite global best exists (``has_global_best`` is a 0-d
    bool tensor), so that a swarm whose every evaluation so far was non-finite is not pulled
    towards an arbitrary point.

    >>> x = torch.zeros(1, 2); v = torch.ones(1, 2)
    >>> velocity_update(x, v, x + 1, x - 1, torch.ones(1, 2), torch.ones(1, 2), omega=0.5, c1=1.0,
    ...                 c2=1.0, max_velocity=10.0, has_global_best=torch.tensor(True))
    tensor([[0.5000, 0.5000]])
    """
    # w v + c1 r1 (pbest - x) + c2 [r2 * has_gbest] (gbest - x): two fused multiply-adds, so that one
    # particle's step is a handful of kernel launches (the global-best position is always finite,
    # so multiplying its term by a 0/1 flag drops it exactly).
    new_velocity = torch.addcmul(velocity * omega, r1, personal_best - position, value=c1)
    new_velocity = torch.addcmul(new_velocity, r2 * has_global_best, global_best - position, value=c2)
    return new_velocity.clamp_(-max_velocity, max_velocity)


def position_update(
    position: Tensor,
    velocity: Tensor,
    new_velocity: Tensor,
    evaluated: Tensor,
    *,
    lower: float,
    upper: float,
    velocity_mirror: bool = True,
    bound_positions: bool = True,
) -> tuple[Tensor, Tensor]:
    """Eq. 8's step ``x' = x + v'`` with ``new_velocity`` from :func:`velocity_update`, kept in the bounds;
    particles never evaluated (``evaluated[i]`` False) keep their position and ``velocity``.

    Every component that left ``[lower, upper]`` has its velocity reversed when ``velocity_mirror``
    is set (the "velocity mirror effect" of the Yarpiz PSO template, so that a particle bounces off
    a wall instead of pushing against it), then the position is clipped to the bounds. With
    ``bound_positions`` False (LB and UB read as bounds of the velocity only) the position is neither
    clipped nor mirrored. Returns the new positions and the new velocities.

    >>> x, v = torch.tensor([[0.0, 0.0]]), torch.tensor([[3.0, -3.0]])
    >>> position_update(x, torch.zeros(1, 2), v, torch.tensor([True]), lower=-1.0, upper=4.0)
    (tensor([[ 3., -1.]]), tensor([[3., 3.]]))
    """
    unclipped = position + new_velocity
    new_position = unclipped.clamp(lower, upper) if bound_positions else unclipped
    if velocity_mirror:  # outside <=> x' < lower or x' > upper, i.e. the clip changed it (never unbounded)
        new_velocity = torch.where(new_position != unclipped, -new_velocity, new_velocity)
    moves = evaluated.unsqueeze(-1)
    return torch.where(moves, new_position, position), torch.where(moves, new_velocity, velocity)


def personal_best_update(
    fitness: Tensor, position: Tensor, best_fitness: Tensor, best_position: Tensor, finite: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """Replaces a personal best on strict improvement by a finite fitness.

    NaN and +-inf never become a best (a NaN comparison is False, and ``-inf`` is excluded
    explicitly because it would win every later comparison). ``finite``: ``is_finite(fitness)`` if the
    caller has it already. Returns
    ``(best_fitness, best_position, improved)``.

    >>> f, p, improved = personal_best_update(torch.tensor([1.0, float("nan"), 3.0]), torch.eye(3),
    ...                                      torch.tensor([2.0, 2.0, 2.0]), torch.zeros(3, 3))
    >>> f, improved
    (tensor([1., 2., 2.]), tensor([ True, False, False]))
    """
    improved = (is_finite(fitness) if finite is None else finite) & (fitness < best_fitness)
    return (
        torch.where(improved, fitness, best_fitness),
        torch.where(improved.unsqueeze(-1), position, best_position),
        improved,
    )


def global_best_update(
    candidate_fitness: Tensor, candidate_position: Tensor, best_fitness: Tensor, best_position: Tensor
) -> tuple[Tensor, Tensor]:
    """Takes the best of ``candidate_fitness`` ``[m]`` if it strictly beats ``best_fitness`` (0-d).

    Candidates are personal bests, which are finite or +inf, so no NaN reaches this point.

    >>> global_best_update(torch.tensor([3.0, 1.0]), torch.tensor([[3.0], [1.0]]),
    ...                    torch.tensor(2.0), torch.tensor([2.0]))
    (tensor(1.), tensor([1.]))
    """
    # `min` over a dimension and `index_select` keep the winner on the device: indexing with a 0-d
    # tensor would read it on the host (`.item()`), a device synchronisation on every step.
    candidate_best, best_index = torch.min(candidate_fitness, dim=0)
    improved = candidate_best < best_fitness
    winner = candidate_position.index_select(0, best_index.reshape(1)).squeeze(0)
    return torch.where(improved, candidate_best, best_fitness), torch.where(improved, winner, best_position)
