"""Adam, the optimizer of the texels: ``torch.optim.Adam``'s update without ``torch.optim``.

Why not ``torch.optim.Adam`` itself: its constructor and first step import ``torch._dynamo``
(``torch.optim.Optimizer.add_param_group`` and ``step`` are wrapped for the compiler), which
took about 2 s of each process on the 2-core AVX2 machine, 1 % of a ``preview`` run and more of
a touch-up (docs/PERFORMANCE.md). The update is the same, operation for
operation, as torch's single-tensor path on CPU tensors (``torch.optim.adam._single_tensor_adam``
with its defaults: no weight decay, no AMSGrad), so the results are bit-identical
(``tests/optim/test_adam.py``), and :meth:`Adam.state_dict` has torch's layout, so a
checkpoint loads into either.
"""

from __future__ import annotations

from typing import Any

import torch

#: The options of a ``torch.optim.Adam`` group that this update has fixed (torch's defaults),
#: written into :meth:`Adam.state_dict` so that torch's optimizer loads it.
TORCH_GROUP_OPTIONS = {"weight_decay": 0, "amsgrad": False, "maximize": False, "foreach": None,
                       "capturable": False, "differentiable": False, "fused": None,
                       "decoupled_weight_decay": False}


def zero_grads(params, set_to_none: bool = True) -> None:
    """Drop (``set_to_none``) or zero the gradients of ``params``, as ``torch.optim`` does."""
    for p in params:
        if p.grad is None:
            continue
        if set_to_none:
            p.grad = None
        else:
            p.grad.detach_().zero_()


class Adam:
    """Adam (Kingma & Ba) over float tensors, in parameter groups like ``torch.optim``'s.

    params: tensors, or dicts ``{"params": [tensors], "lr": float}``; ``lr``, ``betas`` and
    ``eps`` are the defaults of every group. :attr:`param_groups` is a list of dicts whose
    ``"lr"`` may be changed between steps (a schedule).
    """

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        params = list(params)
        groups = params if params and isinstance(params[0], dict) else [{"params": params}]
        self.param_groups: list[dict[str, Any]] = [
            {"lr": lr, "betas": tuple(betas), "eps": eps, **g, "params": list(g["params"])}
            for g in groups]
        self.state: dict[torch.Tensor, dict[str, torch.Tensor]] = {}

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient."""
        for g in self.param_groups:
            beta1, beta2 = g["betas"]
            lr, eps = g["lr"], g["eps"]
            for p in g["params"]:
                if p.grad is None:
                    continue
                st = self.state.get(p)
                if st is None:
                    st = self.state[p] = {
                        "step": torch.tensor(0.0),
                        "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                        "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
                grad, m, v = p.grad, st["exp_avg"], st["exp_avg_sq"]
                st["step"] += 1
                m.lerp_(grad, 1 - beta1)
                v.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                step = st["step"].item()
                bias_correction1 = 1 - beta1 ** step
                bias_correction2 = 1 - beta2 ** step
                step_size = lr / bias_correction1
                denom = (v.sqrt() / bias_correction2 ** 0.5).add_(eps)
                p.addcdiv_(m, denom, value=-step_size)

    def zero_grad(self, set_to_none: bool = True) -> None:
        zero_grads([p for g in self.param_groups for p in g["params"]], set_to_none)

    def state_dict(self) -> dict[str, Any]:
        """``{"state": {index: {"step", "exp_avg", "exp_avg_sq"}}, "param_groups": [...]}``, the
        layout of ``torch.optim.Adam.state_dict()`` (references to the live tensors, as
        torch's: deep-copy it to keep a snapshot)."""
        index, state, groups = 0, {}, []
        for g in self.param_groups:
            ids = []
            for p in g["params"]:
                if p in self.state:
                    state[index] = self.state[p]
                ids.append(index)
                index += 1
            groups.append({**TORCH_GROUP_OPTIONS, **{k: v for k, v in g.items() if k != "params"},
                           "params": ids})
        return {"state": state, "param_groups": groups}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (or ``torch.optim.Adam``'s): moments, steps, rates."""
        groups = state_dict["param_groups"]
        if len(groups) != len(self.param_groups) or any(
                len(a["params"]) != len(b["params"])
                for a, b in zip(groups, self.param_groups, strict=True)):
            raise ValueError("optimizer state does not match the parameters")
        saved = {int(k): v for k, v in state_dict["state"].items()}
        self.state = {}
        for g, sg in zip(self.param_groups, groups, strict=True):
            g["lr"], g["betas"], g["eps"] = sg["lr"], tuple(sg["betas"]), sg["eps"]
            for p, i in zip(g["params"], sg["params"], strict=True):
                if i in saved:
                    s = saved[i]
                    self.state[p] = {"step": s["step"].detach().clone().cpu().float(),
                                     "exp_avg": s["exp_avg"].detach().to(p).clone(),
                                     "exp_avg_sq": s["exp_avg_sq"].detach().to(p).clone()}
