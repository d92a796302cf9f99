"""Multi-objective training by MGDA-UB (Sener and Koltun, NeurIPS 2018), as MotionNet uses it.

Each task's loss is differentiated with respect to the shared features of the network (the
STPN output, "upper bound" form): one cheap backward through the heads per task, then a single
backward of the scaled sum through the encoder. The task scales are the min-norm point of the
convex hull of those gradients (closed form for two tasks, Frank-Wolfe for more); they are
non-negative and sum to one.

The solver works on the T x T Gram matrix of the gradients, on their device, with a fixed
number of iterations (converged iterates stop moving) so that no step synchronises host and
device.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import torch

NORMALIZATIONS = ("none", "l2", "loss", "loss+")


def min_norm_two(
    v11: torch.Tensor, v12: torch.Tensor, v22: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-form ``argmin_{c in [0, 1]} |c a + (1 - c) b|^2`` from ``a.a, a.b, b.b``.

    Returns ``(c, squared norm at c)``; broadcasts over leading dims. When ``a == b`` every
    ``c`` is optimal and 0.5 is returned.
    """
    denom = v11 + v22 - 2.0 * v12
    safe = torch.where(denom > 0, denom, torch.ones_like(denom))
    c = torch.where(denom > 0, (v22 - v12) / safe, torch.full_like(denom, 0.5)).clamp(0.0, 1.0)
    cost = c * c * v11 + 2.0 * c * (1.0 - c) * v12 + (1.0 - c) * (1.0 - c) * v22
    return c, cost


def min_norm_weights(gram: torch.Tensor, max_iter: int = 250, tol: float = 1e-6) -> torch.Tensor:
    """Weights ``w`` on the simplex minimising ``w^T gram w`` (the min-norm convex combination).

    ``gram``: [T, T] Gram matrix of the task gradients. T = 1: ``[1]``; T = 2: closed form;
    T > 2: the best pair (closed form over all pairs) then Frank-Wolfe with exact line search,
    ``max_iter`` iterations, an iterate that moves by less than ``tol`` is frozen. Non-finite
    Gram entries give uniform weights. Returns [T] in gram's dtype, on its device.
    """
    if gram.dim() != 2 or gram.shape[0] != gram.shape[1] or gram.shape[0] < 1:
        raise ValueError(f"gram must be a square [T, T] matrix, got shape {list(gram.shape)}")
    t = gram.shape[0]
    finite = torch.isfinite(gram).all()
    g = torch.where(torch.isfinite(gram), gram, torch.zeros_like(gram))
    uniform = torch.full((t,), 1.0 / t, dtype=g.dtype, device=g.device)
    if t == 1:
        return torch.ones(1, dtype=g.dtype, device=g.device)
    # Best pair: a vertex-pair edge of the simplex, each by the closed form.
    i, j = torch.triu_indices(t, t, offset=1, device=g.device)
    c, cost = min_norm_two(g[i, i], g[i, j], g[j, j])
    best = torch.argmin(cost)
    eye = torch.eye(t, dtype=g.dtype, device=g.device)
    w = c[best] * eye[i[best]] + (1.0 - c[best]) * eye[j[best]]
    if t > 2:
        for _ in range(max_iter):
            direction = g @ w
            k = torch.argmin(direction)
            v11 = w @ direction
            v12 = direction[k]
            v22 = g[k, k]
            step, _ = min_norm_two(v11, v12, v22)
            new = step * w + (1.0 - step) * eye[k]
            moved = (new - w).abs().sum() >= tol
            w = torch.where(moved, new, w)
    return torch.where(finite, w, uniform)


def gradient_normalizers(
    grads: torch.Tensor, losses: torch.Tensor, normalization: str
) -> torch.Tensor:
    """[T] divisors of the task gradients: none 1, l2 ``|g|``, loss ``L``, loss+ ``L |g|``.

    ``grads``: [T, D] flattened task gradients; ``losses``: [T] task loss values (detached).
    """
    if normalization not in NORMALIZATIONS:
        raise ValueError(
            f"mgda.normalization must be one of {list(NORMALIZATIONS)}, got {normalization!r}"
        )
    ones = torch.ones(grads.shape[0], dtype=grads.dtype, device=grads.device)
    if normalization == "none":
        return ones
    norms = torch.linalg.vector_norm(grads, dim=1)
    if normalization == "l2":
        out = norms
    elif normalization == "loss":
        out = losses.to(grads.dtype)
    else:
        out = losses.to(grads.dtype) * norms
    # A zero divisor (a task with no gradient or zero loss) leaves that gradient as it is.
    return torch.where(out > 0, out, ones)


class MGDA:
    """The MGDA-UB hook: balances the tasks of the loss terms by the min-norm solver.

    Args:
        normalization: gradient normalisation before solving: "none" (the authors' runs),
            "l2", "loss", "loss+".
        fixed_tasks: tasks left out of the balancing and added with their plain weights (the
            authors add the consistency terms that way). Names of absent tasks are ignored.
        task_weights: extra multipliers applied after solving (official: ``{cls: 2.0}``).
        max_iter, tol: Frank-Wolfe settings (more than two tasks).
        grad_scale: the task losses are multiplied by it before differentiating; the
            solution does not depend on it, so under 16-bit precision a large value (e.g.
            1024) keeps small gradients from underflowing.
    """

    def __init__(
        self,
        normalization: str = "none",
        fixed_tasks: Iterable[str] = (),
        task_weights: Mapping[str, float] | None = None,
        max_iter: int = 250,
        tol: float = 1e-6,
        grad_scale: float = 1.0,
    ) -> None:
        if normalization not in NORMALIZATIONS:
            raise ValueError(
                f"mgda.normalization must be one of {list(NORMALIZATIONS)}, got {normalization!r}"
            )
        self.normalization = normalization
        self.fixed_tasks = tuple(str(t) for t in (fixed_tasks or ()))
        self.task_weights = {str(k): float(v) for k, v in dict(task_weights or {}).items()}
        for k, v in self.task_weights.items():
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"mgda.task_weights[{k!r}] must be a number >= 0, got {v}")
        if int(max_iter) < 0:
            raise ValueError(f"mgda.max_iter must be >= 0, got {max_iter}")
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        if not (math.isfinite(grad_scale) and grad_scale > 0):
            raise ValueError(f"mgda.grad_scale must be a number > 0, got {grad_scale}")
        self.grad_scale = float(grad_scale)

    def balanced(self, tasks: Iterable[str]) -> list[str]:
        """The tasks among ``tasks`` that the solver balances, in order."""
        return [t for t in tasks if t not in self.fixed_tasks]

    def check_tasks(self, tasks: Sequence[str]) -> None:
        """Refuse a configuration the hook cannot work with (names the tasks)."""
        if not self.balanced(tasks):
            raise ValueError(
                f"mgda: every task {list(tasks)} is in mgda.fixed_tasks; "
                "at least one task must be balanced"
            )
        unknown = sorted(set(self.task_weights) - set(tasks))
        if unknown:
            raise ValueError(
                f"mgda.task_weights names tasks {unknown} that no loss term has "
                f"(tasks: {list(tasks)})"
            )

    def scales(
        self, task_losses: Mapping[str, torch.Tensor], shared: Sequence[torch.Tensor]
    ) -> torch.Tensor:
        """[T] min-norm scales of the balanced tasks (in ``balanced`` order), detached.

        ``task_losses``: the weighted sum of each task's terms; ``shared``: the shared feature
        tensors (those of both clips of a train pair) the gradients are taken against.
        """
        names = self.balanced(task_losses)
        flat = []
        for name in names:
            loss = task_losses[name]
            if loss.requires_grad:
                grads = torch.autograd.grad(
                    loss * self.grad_scale, list(shared), retain_graph=True, allow_unused=True
                )
            else:
                grads = (None,) * len(shared)
            flat.append(
                torch.cat(
                    [
                        (torch.zeros_like(f) if g is None else g).reshape(-1).float()
                        for g, f in zip(grads, shared, strict=True)
                    ]
                )
            )
        grads = torch.stack(flat)  # [T, D]
        losses = torch.stack([task_losses[n].detach().float() for n in names])
        grads = grads / gradient_normalizers(grads, losses, self.normalization)[:, None]
        return min_norm_weights(grads @ grads.T, self.max_iter, self.tol).detach()

    def combine(
        self, task_losses: Mapping[str, torch.Tensor], shared: Sequence[torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``sum_t task_weight_t * scale_t * L_t + sum_fixed L_f`` and the scale of each task."""
        names = self.balanced(task_losses)
        scale = self.scales(task_losses, shared)
        total = sum(
            self.task_weights.get(n, 1.0) * scale[k] * task_losses[n] for k, n in enumerate(names)
        )
        for name, loss in task_losses.items():
            if name not in names:
                total = total + loss
        return total, {n: scale[k] for k, n in enumerate(names)}

    def __repr__(self) -> str:
        return (
            f"MGDA(normalization={self.normalization!r}, fixed_tasks={list(self.fixed_tasks)}, "
            f"task_weights={self.task_weights})"
        )
