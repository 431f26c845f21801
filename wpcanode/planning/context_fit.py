"""The context fitted through f and g (``mppi.latent_estimate = fit``; beyond the paper, docs/models.md).

Phase 2's adaptive module h regresses z~ onto g(e) from a fixed window of M transitions, so after a change
its estimate moves over most of that window. This estimator instead finds the privileged context e whose
latent g(e) makes the frozen State Net f explain the recent transitions best, for several windows at once,
and takes the longest window whose estimate still agrees with every shorter one (the intersection of
confidence intervals rule, Goldenshluger & Nemirovski 1997; Katkovnik 1999): in a steady context the longest
window (least noise), right after a change a short one (no lag).

Per world and window w (2, 4, 8, ... up to the longest: mppi.latent_fit_window, at most the history M), a
Gauss-Newton fit from that window's last estimate:

    e_w = argmin_e sum over the last w transitions |(f-step(x_i, u_i, g(e)) - x_{i+1}) / delta_std|^2

over the components of e that varied in the training data (the others stay at their training value: g has
never seen them move), in normalised units bounded to +-BOUND training standard deviations. Each estimate's
standard deviation is s sqrt(diag (J^T J)^-1), s the residuals' robust scale (1.4826 x their median absolute
value over the longest window at the last chosen estimate). The chosen window is the longest j for which the
intervals e_i +- gamma sigma_i, i <= j, still intersect in every component. z = g(e_chosen).

``mppi.latent_estimate = handover`` takes h's z~ (led) in a settled context and this fit's z from a change the rule
detects (a chosen window shorter than the longest) until h's history holds only transitions since (``handover``).

It needs f and g only (h gives z before the first transition is seen). Torch on the planner's device, on
Warp's stream; not capturable in a Warp graph."""

from __future__ import annotations

from contextlib import nullcontext

import torch
import warp as wp

from ..learning.models import ContextDynamics

BOUND = 3.0  # the fitted e within the training mean +- BOUND training standard deviations
ITERATIONS = 2  # Gauss-Newton steps per window and control step (each from the window's last estimate)
DAMPING = 1e-6  # Levenberg's term on J^T J (in normalised e units)
SCALE_ROWS = 4  # transitions needed before the residuals' scale is measured (before: 1, in delta_std units)
STEP = 1e-3  # the forward differences' step (normalised e units: a thousandth of the training spread)


def fit_windows(history: int) -> list[int]:
    """The fit's windows for a history of M transitions: 2, 4, 8, ... below M, and M."""
    out, w = [], 2
    while w < history:
        out.append(w)
        w *= 2
    return out + [history]


def varied_context(model: ContextDynamics) -> list[int]:
    """The components of e that varied in the model's training data. ContextDynamics.fit_normalisation sets
    the standard deviation of a component with no spread (below 1e-6) to exactly 1 and its mean to the constant;
    such a component is held there. All of them if none varied."""
    varied = [i for i in range(model.ne) if float(model.e_std[i]) != 1.0]
    return varied or list(range(model.ne))


class ContextFit:
    """The fit for E worlds of one planner: ``reset()`` at an episode's start, ``pushed()`` whenever a row
    enters the planner's history, ``__call__(history, x, z_module) -> z`` each control step. ``order`` 0 fits
    one context per window, 1 a context changing linearly in time over it (its value at the latest transition
    is the estimate: no lag on a trend, more noise where there is none)."""

    def __init__(self, model: ContextDynamics, worlds: int, gamma: float, device, order: int = 0, longest: int = 0):
        self.model, self.gamma, self.device, self.order = model, float(gamma), wp.get_device(device), int(order)
        self.network = model.inference_network()  # f without autograd (the planner's torch rollouts' own)
        m, dev = model.config.history, model.e_mean.device
        top = min(longest, m) if longest > 0 else m
        self.windows = [w for w in fit_windows(top) if w >= 2 * (self.order + 1)] or [top]
        self.dims = torch.tensor(varied_context(model), device=dev)
        sizes = torch.tensor(self.windows, device=dev)
        # every window's transitions, concatenated: transition i goes from history row i (with its action) to
        # row i + 1 (the last to the current state); window j the last windows[j] of the M
        self.rows = torch.cat([torch.arange(m - w, m, device=dev) for w in self.windows])
        self.segment = torch.repeat_interleave(torch.arange(len(self.windows), device=dev), sizes)
        self.time = (self.rows + 1 - m).float() / m  # each transition's time before the latest, in histories
        nd = len(self.dims)
        # per window, normalised: the context's level at the latest transition (and its slope per history)
        self.params = torch.zeros(worlds, len(self.windows), nd * (self.order + 1), device=dev)
        self.chosen = torch.zeros(worlds, self.params.shape[-1], device=dev)
        self.window = torch.zeros(worlds, dtype=torch.long, device=dev)  # the chosen window's index
        # per world, the control steps since the last change the rule detected (M at the start: h's z~ until the
        # first): the handover's mask
        self.since = torch.full((worlds,), m, dtype=torch.long, device=dev)
        self.seen = 0

    def reset(self) -> None:
        """A new episode: every window's estimate at the training mean, no transitions seen."""
        self.params.zero_()
        self.chosen.zero_()
        self.window.zero_()
        self.since.fill_(self.model.config.history)
        self.seen = 0

    def pushed(self) -> None:
        """One more (x, u) row in the history: one more transition once the next state is seen."""
        self.seen += 1

    def handover(self, z_module: wp.array, z_fit: wp.array) -> wp.array:
        """``mppi.latent_estimate = handover``: per world h's z (led) unless the rule detected a change (a chosen
        window shorter than the longest, once the longest has seen its transitions) in the last M control steps,
        the fit's z from the change until h's history of M transitions holds only transitions since."""
        if self.seen == 0:
            return z_module
        settled = (self.since >= self.model.config.history)[:, None]
        return wp.from_torch(torch.where(settled, wp.to_torch(z_module), wp.to_torch(z_fit)).contiguous())

    def context(self, level: torch.Tensor) -> torch.Tensor:
        """The full normalised e (..., ne) with the fitted components at ``level`` (..., nd), the others at 0."""
        e = torch.zeros(*level.shape[:-1], self.model.ne, device=level.device, dtype=level.dtype)
        e[..., self.dims] = level
        return e

    def step_residuals(self, e: torch.Tensor, x0, u0, x1) -> torch.Tensor:
        """(E, S, nx) one-step residuals in delta_std units of transitions (E, S, .) for their normalised contexts
        e (E, S, ne)."""
        m = self.model
        z = m.encode(m.e_mean + m.e_std * e)
        n, s = x0.shape[:2]
        pred = m.step(x0.reshape(n * s, -1), u0.reshape(n * s, -1), z.reshape(n * s, -1), self.network)
        return (pred.reshape(x1.shape) - x1) / m.delta_std

    def residuals(self, params: torch.Tensor, x0, u0, x1, valid) -> torch.Tensor:
        """(E, S, nx) ``step_residuals`` of every window's rows for the parameters ``params`` (E, J, P) (masked
        rows zero)."""
        nd = len(self.dims)
        level = params[..., :nd][:, self.segment]  # (E, S, nd)
        if self.order:
            level = level + params[..., nd:][:, self.segment] * self.time[None, :, None]
        return self.step_residuals(self.context(level), x0, u0, x1) * valid[None, :, None]

    def __call__(self, history: wp.array, x: wp.array, z_module: wp.array) -> wp.array:
        if self.seen == 0:
            return z_module
        stream = nullcontext() if self.device.is_cpu else torch.cuda.stream(wp.stream_to_torch(self.device))
        with torch.no_grad(), stream:
            return wp.from_torch(self.fit(wp.to_torch(history), wp.to_torch(x)).contiguous())

    def estimate(self) -> torch.Tensor:
        """The chosen normalised e (E, ne) at the latest transition."""
        return self.context(self.chosen[:, : len(self.dims)])

    def fit(self, history: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """z (E, nz) from the history (E, M, nx + nu) and the current state (E, nx)."""
        m, nx, nd = self.model, self.model.nx, len(self.dims)
        states = torch.cat([history[..., :nx], x[:, None]], dim=1)
        x0, u0, x1 = states[:, self.rows], history[:, self.rows, nx:], states[:, self.rows + 1]
        valid = (self.rows >= m.config.history - self.seen).to(x0.dtype)
        # the residuals' scale: at the last chosen estimate, over the longest window
        if self.seen >= SCALE_ROWS:
            count = min(self.windows[-1], self.seen)  # the longest window's seen rows: the last of self.rows
            rows = slice(len(self.rows) - count, None)
            level = self.chosen[:, None, :nd].expand(-1, count, -1)
            if self.order:
                level = level + self.chosen[:, None, nd:] * self.time[None, rows, None]
            r = self.step_residuals(self.context(level), x0[:, rows], u0[:, rows], x1[:, rows])
            scale = 1.4826 * r.abs().flatten(1).median(1).values.clamp_min(1e-3)
        else:
            scale = torch.ones(x0.shape[0], device=x0.device)
        params, n = self.params, self.params.shape[-1]
        eye = torch.eye(n, device=x0.device)
        for _ in range(ITERATIONS):
            r = self.residuals(params, x0, u0, x1, valid)
            jac = []  # forward differences: one plain pass per parameter (a fifth of a forward-mode pass's CPU time)
            for i in range(n):
                moved = params.clone()
                moved[..., i] += STEP
                jac.append((self.residuals(moved, x0, u0, x1, valid) - r) / STEP)
            jac = torch.stack(jac, dim=-1)  # (E, S, nx, P)
            jtj = torch.zeros(*params.shape[:2], n, n, device=x0.device).index_add_(
                1, self.segment, torch.einsum("esxa,esxb->esab", jac, jac)
            )
            jtr = torch.zeros(*params.shape[:2], n, device=x0.device).index_add_(
                1, self.segment, torch.einsum("esxa,esx->esa", jac, r)
            )
            params = params - torch.linalg.solve(jtj + DAMPING * eye, jtr[..., None])[..., 0]
            params = torch.cat([params[..., :nd].clamp(-BOUND, BOUND), params[..., nd:]], dim=-1)
        self.params = params
        # the intersection of confidence intervals on the level, windows from the shortest
        variance = torch.linalg.inv(jtj + DAMPING * eye).diagonal(dim1=-2, dim2=-1)[..., :nd]
        sigma = scale[:, None, None] * variance.sqrt()
        level = params[..., :nd]
        low = (level - self.gamma * sigma).cummax(dim=1).values
        high = (level + self.gamma * sigma).cummin(dim=1).values
        agree = (low <= high).all(dim=-1).long().cumprod(dim=1)  # (E, J): windows <= j all intersect
        self.window = (agree.sum(dim=1) - 1).clamp_min(0)
        self.chosen = params[torch.arange(params.shape[0], device=params.device), self.window]
        changed = (self.window < len(self.windows) - 1) & (self.seen >= self.windows[-1])
        self.since = torch.where(changed, 0, self.since + 1)
        return m.encode(m.e_mean + m.e_std * self.estimate())
