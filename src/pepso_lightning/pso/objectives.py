"""Standard PSO test functions on batches of positions ``[m, d]`` -> costs ``[m]``.

Used by the tests and by ``benchmarks/pso_core_vs_pyswarms.py``; each has its minimum 0.

>>> sphere(torch.zeros(2, 3))
tensor([0., 0.])
>>> rosenbrock(torch.ones(1, 2))
tensor([0.])
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sphere(x: Tensor) -> Tensor:
    """``sum x_i^2``, minimum at 0."""
    return (x * x).sum(dim=-1)


def rosenbrock(x: Tensor) -> Tensor:
    """``sum 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2``, minimum at (1, ..., 1)."""
    head, tail = x[..., :-1], x[..., 1:]
    return (100.0 * (tail - head * head) ** 2 + (1.0 - head) ** 2).sum(dim=-1)


def rastrigin(x: Tensor) -> Tensor:
    """``10 d + sum x_i^2 - 10 cos(2 pi x_i)``, minimum at 0, many local minima."""
    return 10.0 * x.shape[-1] + (x * x - 10.0 * torch.cos(2.0 * math.pi * x)).sum(dim=-1)


OBJECTIVES = {"sphere": sphere, "rosenbrock": rosenbrock, "rastrigin": rastrigin}
