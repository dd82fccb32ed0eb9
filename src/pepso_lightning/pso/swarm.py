"""The swarm: PSO state as tensors on one device, with an ask/tell interface."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from pepso_lightning.pso import functional
from pepso_lightning.pso.config import SwarmConfig
from pepso_lightning.seeds import derive_seed, seed_of_state

Indices = None | int | slice | Tensor

# 2: SwarmConfig.velocity_mirror (version-1 swarms only clipped). 3: the reseed on another device
# type draws from the stream "swarm_device_reseed" of pepso_lightning.seeds. Only this version loads.
_STATE_VERSION = 3
#: Per-particle state, one row per particle: what :meth:`Swarm.merge` takes row by row.
PARTICLE_FIELDS = ("position", "velocity", "best_position", "best_fitness", "evaluated")
_TENSOR_FIELDS = (
    "position",
    "velocity",
    "best_position",
    "best_fitness",
    "global_best_position",
    "global_best_fitness",
    "evaluated",
    "nonfinite_count",
)


class Swarm:
    """A global-best particle swarm whose state lives in tensors on ``device``.

    ``ask`` moves particles (Eq. 7-8) and returns their positions; ``tell`` scores them and updates
    personal and global bests on strict improvement; ``end_epoch`` damps the inertia weight. None
    of the three reads a tensor value on the host, so on a GPU they queue work and return.

    A particle that has never been told a fitness is returned unmoved by ``ask``: in PE-PSO the
    first epoch evaluates every particle at its initial position before any of them moves.

    Args:
        num_particles: number of particles N (PE-PSO: training batches per epoch).
        dim: dimension D of a position (PE-PSO: the batch size).
        config: hyper-parameters; :class:`SwarmConfig` defaults if omitted.
        generator: random source for the initial positions and r1, r2; must live on ``device``.
            Defaults to a fresh generator seeded with ``seed``.
        seed: seed of the default generator.
        device: where the state lives.
        dtype: floating dtype of positions, velocities and fitness values.

    Example, 10-D sphere:

    >>> swarm = Swarm(40, 10, SwarmConfig(omega=0.7, omega_damp=1.0, c1=1.5, c2=1.5, lower=-5, upper=5), seed=0)
    >>> for _ in range(300):
    ...     x = swarm.ask()
    ...     swarm.tell((x ** 2).sum(dim=1))
    >>> bool(swarm.global_best_fitness < 1e-6)
    True
    """

    def __init__(
        self,
        num_particles: int,
        dim: int,
        config: SwarmConfig | None = None,
        *,
        generator: torch.Generator | None = None,
        seed: int = 0,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        if isinstance(num_particles, bool) or not isinstance(num_particles, int) or num_particles < 1:
            raise ValueError(f"`num_particles` must be a positive int, got {num_particles!r}")
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"`dim` must be a positive int, got {dim!r}")
        if not dtype.is_floating_point:
            raise ValueError(f"`dtype` must be a floating dtype, got {dtype}")
        self.config = config if config is not None else SwarmConfig()
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        if generator is None:
            generator = torch.Generator(device=self.device)
            generator.manual_seed(seed)
        elif generator.device.type != self.device.type:
            raise ValueError(f"`generator` lives on {generator.device}, the swarm on {self.device}")
        self.generator = generator
        # The current inertia weight w: config.omega (its initial value) damped once per epoch.
        self.inertia = float(self.config.omega)
        self.iteration = 0  # epochs completed, i.e. how often the inertia was damped

        self.position = self._uniform(num_particles, dim)
        self.velocity = torch.zeros_like(self.position)
        self.best_position = self.position.clone()
        self.best_fitness = torch.full((num_particles,), float("inf"), device=self.device, dtype=dtype)
        self.global_best_position = self.position[0].clone()  # unused until a finite fitness arrives
        self.global_best_fitness = torch.tensor(float("inf"), device=self.device, dtype=dtype)
        self.evaluated = torch.zeros(num_particles, dtype=torch.bool, device=self.device)
        self.nonfinite_count = torch.zeros((), dtype=torch.int64, device=self.device)

    def merge(self, take_rows: Callable[[Tensor], Tensor], global_bests: tuple[Tensor, Tensor] | None = None) -> None:
        """Combines copies of this swarm (e.g. one per DDP rank) in place: every per-particle field
        (:data:`PARTICLE_FIELDS`) becomes ``take_rows(field)``, and given candidate global bests
        (``fitness [K]``, ``positions [K, D]``), the best of them becomes the global best.

        >>> swarm = Swarm(3, 2, seed=0)
        >>> swarm.merge(lambda field: field.flip(0))  # particle k takes particle 2 - k's state
        >>> swarm.merge(lambda f: f, (torch.tensor([2.0, 1.0]), torch.tensor([[0.0, 0.0], [1.0, 1.0]])))
        >>> swarm.global_best_fitness.item(), swarm.global_best_position.tolist()
        (1.0, [1.0, 1.0])
        """
        for name in PARTICLE_FIELDS:
            value = getattr(self, name)
            merged = take_rows(value.to(torch.uint8)).bool() if value.dtype == torch.bool else take_rows(value)
            if merged.shape != value.shape:
                raise ValueError(
                    f"merge: take_rows changed the shape of {name} from {tuple(value.shape)} to {tuple(merged.shape)}"
                )
            setattr(self, name, merged)
        if global_bests is not None:
            fitness, positions = global_bests
            best = torch.argmin(fitness)  # never nan: a swarm keeps inf until a finite fitness arrives
            self.global_best_fitness = fitness[best].clone().to(self.dtype)
            self.global_best_position = positions[best].clone().to(self.dtype)

    # ------------------------------------------------------------------ shape
    @property
    def num_particles(self) -> int:
        return self.position.shape[0]

    @property
    def dim(self) -> int:
        return self.position.shape[1]

    def _uniform(self, n: int, d: int) -> Tensor:
        lower, upper = self.config.lower, self.config.upper
        u = torch.rand((n, d), generator=self.generator, device=self.device, dtype=self.dtype)
        return lower + (upper - lower) * u

    def _select(self, indices: Indices) -> tuple[slice | Tensor, int, bool]:
        """Normalises ``indices`` to (index, count, squeeze) without reading device values."""
        n = self.num_particles
        if indices is None:
            return slice(None), n, False
        if isinstance(indices, bool):
            raise TypeError("`indices` must be None, an int, a slice or an integer tensor, got a bool")
        if isinstance(indices, int):
            if not -n <= indices < n:
                raise IndexError(f"particle index {indices} is out of range for a swarm of {n} particles")
            k = indices % n
            return slice(k, k + 1), 1, True
        if isinstance(indices, slice):
            return indices, len(range(*indices.indices(n))), False
        if isinstance(indices, Tensor):
            if indices.dtype in (torch.bool,) or indices.dtype.is_floating_point or indices.dim() != 1:
                raise TypeError(
                    f"`indices` tensor must be 1-D integer, got {indices.dtype} of shape {tuple(indices.shape)}"
                )
            return indices.to(self.device), indices.numel(), False
        raise TypeError(f"`indices` must be None, an int, a slice or an integer tensor, got {type(indices).__name__}")

    # ------------------------------------------------------------------ PSO
    def ask(self, indices: Indices = None) -> Tensor:
        """Moves the selected particles one step and returns their positions.

        Returns ``[m, dim]`` for a slice, a tensor or None (all particles), ``[dim]`` for an int.
        """
        index, m, squeeze = self._select(indices)
        r = torch.rand((2, m, self.dim), generator=self.generator, device=self.device, dtype=self.dtype)
        cfg = self.config
        position, velocity = self.position[index], self.velocity[index]
        new_velocity = functional.velocity_update(
            position,
            velocity,
            self.best_position[index],
            self.global_best_position,
            r[0],
            r[1],
            omega=self.inertia,
            c1=cfg.c1,
            c2=cfg.c2,
            max_velocity=cfg.max_velocity,
            # The global best is +inf until a finite fitness arrives, never NaN or -inf.
            has_global_best=self.global_best_fitness < float("inf"),
        )
        position, velocity = functional.position_update(
            position,
            velocity,
            new_velocity,
            self.evaluated[index],
            lower=cfg.lower,
            upper=cfg.upper,
            velocity_mirror=cfg.velocity_mirror,
            bound_positions=cfg.bound_positions,
        )
        self.position[index] = position
        self.velocity[index] = velocity
        return position[0] if squeeze else position

    def tell(self, fitness: Tensor | float, indices: Indices = None) -> None:
        """Scores the selected particles (lower is better) and updates personal and global bests."""
        index, m, _ = self._select(indices)
        fitness = torch.as_tensor(fitness).to(device=self.device, dtype=self.dtype).reshape(-1)
        if fitness.numel() != m:
            raise ValueError(f"`fitness` has {fitness.numel()} values for {m} selected particles")
        finite = functional.is_finite(fitness)
        best_fitness, best_position, _ = functional.personal_best_update(
            fitness, self.position[index], self.best_fitness[index], self.best_position[index], finite
        )
        self.best_fitness[index] = best_fitness
        self.best_position[index] = best_position
        self.evaluated[index] = True
        self.nonfinite_count += (~finite).sum()
        self.global_best_fitness, self.global_best_position = functional.global_best_update(
            best_fitness, best_position, self.global_best_fitness, self.global_best_position
        )

    def end_epoch(self) -> None:
        """Damps the inertia weight: ``w <- w * omega_damp`` (after each PE-PSO epoch)."""
        self.inertia *= self.config.omega_damp
        self.iteration += 1

    # ------------------------------------------------------------------ resizing
    def resize(self, num_particles: int | None = None, dim: int | None = None) -> None:
        """Keeps the first particles and coordinates; new ones start fresh (uniform, unevaluated).

        Used when the number of batches or the batch size changes between runs. Personal and global
        best fitness values are kept: they were measured on the old slack coordinates.
        """
        n_new = self.num_particles if num_particles is None else num_particles
        d_new = self.dim if dim is None else dim
        if n_new < 1 or d_new < 1:
            raise ValueError(f"cannot resize a swarm to {n_new} particles of dimension {d_new}")
        n_keep, d_keep = min(n_new, self.num_particles), min(d_new, self.dim)
        fresh = self._uniform(n_new, d_new)

        def fit(old: Tensor, fill: Tensor) -> Tensor:
            out = fill.clone()
            out[:n_keep, :d_keep] = old[:n_keep, :d_keep]
            return out

        self.position = fit(self.position, fresh)
        self.velocity = fit(self.velocity, torch.zeros_like(fresh))
        self.best_position = fit(self.best_position, fresh)
        best_fitness = torch.full((n_new,), float("inf"), device=self.device, dtype=self.dtype)
        best_fitness[:n_keep] = self.best_fitness[:n_keep]
        self.best_fitness = best_fitness
        evaluated = torch.zeros(n_new, dtype=torch.bool, device=self.device)
        evaluated[:n_keep] = self.evaluated[:n_keep]
        self.evaluated = evaluated
        gbest = fresh[0].clone()
        gbest[:d_keep] = self.global_best_position[:d_keep]
        self.global_best_position = gbest

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """The whole swarm as CPU tensors and primitives (loads with ``torch.load(weights_only=True)``)."""
        state: dict[str, Any] = {name: getattr(self, name).detach().cpu().clone() for name in _TENSOR_FIELDS}
        state.update(
            version=_STATE_VERSION,
            config=self.config.to_dict(),
            omega=self.inertia,  # the key of the state's version 1 and 2
            iteration=self.iteration,
            generator_state=self.generator.get_state(),
            generator_device=self.generator.device.type,
            dtype=str(self.dtype).removeprefix("torch."),
        )
        return state

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], device: torch.device | str | None = None) -> Swarm:
        """Rebuilds a swarm saved by :meth:`state_dict`, on ``device``."""
        missing = [k for k in (*_TENSOR_FIELDS, "config", "omega", "iteration", "generator_state") if k not in state]
        if missing:
            raise KeyError(f"swarm state is missing {missing}; it was not written by Swarm.state_dict()")
        version = state.get("version", 1)
        if version != _STATE_VERSION:
            raise ValueError(
                f"swarm state version {version!r}; this code reads version {_STATE_VERSION} only (each version "
                "draws other random numbers): start the run afresh, or continue it with the pepso_lightning "
                "release that wrote it"
            )
        dtype = getattr(torch, state.get("dtype", "float32"))
        n, d = state["position"].shape
        config = dict(state["config"])
        swarm = cls(n, d, SwarmConfig(**config), device=device, dtype=dtype)
        for name in _TENSOR_FIELDS:
            value = state[name].to(swarm.device)
            setattr(swarm, name, value.to(dtype) if value.dtype.is_floating_point else value)
        swarm.inertia = float(state["omega"])
        swarm.iteration = int(state["iteration"])
        if state.get("generator_device", "cpu") == swarm.device.type:
            swarm.generator.set_state(state["generator_state"])
        else:
            # CPU and CUDA generators keep incompatible states; derive a seed so that the run stays reproducible.
            seed = derive_seed(seed_of_state(state["generator_state"]), "swarm_device_reseed", swarm.iteration)
            swarm.generator.manual_seed(seed)
            warnings.warn(
                f"swarm random state was saved on {state.get('generator_device')} and is loaded on "
                f"{swarm.device.type}; the random stream is reseeded deterministically (seed {seed})",
                stacklevel=2,
            )
        return swarm
