"""What SGLD, pSGLD and SGHMC share: validation, noise, clipping, a divergence-safe commit.

This file is about the *mechanics* of a stochastic-gradient MCMC optimizer
under the ``torch.optim.Optimizer`` contract, not about any one update rule:
each subclass writes its rule once, in ``_propose``, as a pure function of the
current parameter, its gradient, the group's hyper-parameters, the state and
the noise. The base class

* reads (and optionally clips) gradients, skipping parameters whose ``grad`` is
  ``None`` exactly as torch's own optimizers do;
* draws the Gaussian noise from the optimizer's ``generator`` (one
  ``randn(p.shape)`` per parameter with a gradient, in ``param_groups`` order,
  so a test can replay it exactly);
* commits all proposals at once, and only if every new value is finite. A
  non-finite proposal raises :class:`DivergenceError` and leaves every
  parameter and every state buffer at its last finite value — never NaN.
"""

from __future__ import annotations

import abc
import math

import torch

# ---------------------------------------------------------------------------
# Errors and validation


class DivergenceError(FloatingPointError):
    """An update would have made a parameter (or a state buffer) non-finite.

    Raised by ``step``; the parameters keep their last finite values, so the
    caller can lower the step size (or set ``grad_clip``) and continue.
    """


def check_number(name: str, value, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False) -> float:
    """Validate a scalar hyper-parameter; raise ``ValueError`` naming it.

    Returns ``float(value)``.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if not (torch.is_tensor(value) and value.numel() == 1):
            raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low}, got {value}")
    if high is not None and (value > high or (high_open and value == high)):
        raise ValueError(f"{name} must be {'<' if high_open else '<='} {high}, got {value}")
    return value


def check_common(lr, temperature, grad_clip) -> None:
    """The hyper-parameters every sampler here has: ``lr > 0``, ``temperature >= 0``,
    ``grad_clip`` ``None`` or ``> 0``."""
    check_number("lr", lr, low=0.0, low_open=True)
    check_number("temperature", temperature, low=0.0)
    if grad_clip is not None:
        check_number("grad_clip", grad_clip, low=0.0, low_open=True)


# ---------------------------------------------------------------------------
# The shared optimizer


class StochasticGradientMCMC(torch.optim.Optimizer, abc.ABC):
    """Base class: subclasses define ``_propose`` (the update rule) and ``name``.

    Args:
        params: iterable of tensors or of dicts (param groups), as for any
            ``torch.optim.Optimizer``.
        defaults: the group hyper-parameters (already validated).
        generator: ``torch.Generator`` for the injected noise, or ``None`` for
            torch's default generator. Noise is drawn on the generator's device
            and moved to the parameter's, so a CPU generator drives CUDA
            parameters reproducibly.
    """

    name = "StochasticGradientMCMC"

    def __init__(self, params, defaults: dict, generator: torch.Generator | None = None):
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator or None, got {generator!r}")
        super().__init__(params, defaults)
        self.generator = generator

    # -- pieces the subclasses use ------------------------------------------

    def _noise(self, p: torch.Tensor, temperature: float) -> torch.Tensor:
        """``sqrt(T) * xi`` with ``xi ~ N(0, I)`` of ``p``'s shape; zeros (no draw) at T = 0."""
        if temperature == 0.0:
            return torch.zeros_like(p)
        g = self.generator
        device = p.device if g is None else g.device
        xi = torch.randn(p.shape, generator=g, dtype=p.dtype, device=device).to(p.device)
        return xi if temperature == 1.0 else math.sqrt(temperature) * xi

    @staticmethod
    def _grad(p: torch.Tensor, group: dict) -> torch.Tensor:
        """The gradient of ``L~``, clamped to ``[-grad_clip, grad_clip]`` when set."""
        grad = p.grad
        if grad.is_sparse:
            raise ValueError("sparse gradients are not supported (parameter of shape "
                             f"{tuple(p.shape)})")
        clip = group.get("grad_clip")
        # Elementwise clamping (clip_grad_value_ semantics) keeps parallel chains
        # stacked in one tensor independent; a norm clip would couple them.
        return grad if clip is None else grad.clamp(-clip, clip)

    @abc.abstractmethod
    def _propose(self, p: torch.Tensor, grad: torch.Tensor, group: dict, state: dict):
        """Return ``(new_p, new_state)`` without modifying anything."""
        ...

    def _check_group(self, group: dict) -> None:
        """Raise ``ValueError`` naming any out-of-range hyper-parameter of ``group``."""
        check_common(group["lr"], group["temperature"], group["grad_clip"])

    def add_param_group(self, param_group: dict) -> None:
        """torch's ``add_param_group``, plus validation of the group's hyper-parameters.

        A group that fails validation is removed again before the error is
        raised, so the optimizer is left exactly as it was (a bad group kept in
        ``param_groups`` would make every later ``step`` raise).
        """
        super().add_param_group(param_group)
        try:
            self._check_group(self.param_groups[-1])
        except ValueError:
            self.param_groups.pop()
            raise

    # -- the torch.optim contract ------------------------------------------

    @torch.no_grad()
    def step(self, closure=None):
        """One update of every parameter that has a gradient.

        Args:
            closure: optional callable that re-evaluates the loss ``L~`` and
                calls ``backward``; its value is returned.
        Raises:
            DivergenceError: if a gradient or a proposed value is not finite;
                nothing is changed in that case.
        """
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        proposals = []
        for gi, group in enumerate(self.param_groups):
            self._check_group(group)  # a scheduler or a user may have changed it
            for pi, p in enumerate(group["params"]):
                if p.grad is None:
                    continue
                grad = self._grad(p, group)
                new_p, new_state = self._propose(p, grad, group, self.state[p])
                proposals.append((gi, pi, p, grad, new_p, new_state))
        if not proposals:
            return loss
        checks = [torch.isfinite(t).all() for *_, new_p, new_state in proposals
                  for t in (new_p, *(v for v in new_state.values() if torch.is_tensor(v)))]
        if not bool(torch.stack([c.to(checks[0].device) for c in checks]).all()):
            self._raise_divergence(proposals)
        for _, _, p, _, new_p, new_state in proposals:
            p.copy_(new_p)
            state = self.state[p]
            state.update(new_state)
            state["step"] = state.get("step", 0) + 1
        return loss

    def _raise_divergence(self, proposals) -> None:
        for gi, pi, p, grad, new_p, new_state in proposals:
            bad_state = [k for k, v in new_state.items()
                         if torch.is_tensor(v) and not bool(torch.isfinite(v).all())]
            if bool(torch.isfinite(new_p).all()) and not bad_state:
                continue
            step = self.state[p].get("step", 0)
            grad_finite = bool(torch.isfinite(grad).all())
            what = ("its gradient is not finite" if not grad_finite
                    else f"the update is not finite (max |grad| = {grad.abs().max().item():.3g})")
            where = f"parameter {pi} (shape {tuple(p.shape)}) of param group {gi}"
            raise DivergenceError(
                f"{self.name} diverged at step {step}: {what} for {where}, with "
                f"lr={self.param_groups[gi]['lr']:.3g}. All parameters were left at their "
                "last finite values. Lower lr, set grad_clip, or check the loss.")

    # -- the generator travels with the state dict, for exact resume --------

    def state_dict(self):
        """torch's state dict plus ``generator_state`` (the noise generator's state, or None)."""
        sd = super().state_dict()
        sd["generator_state"] = None if self.generator is None else self.generator.get_state()
        return sd

    def load_state_dict(self, state_dict) -> None:
        """Load torch's state dict and the noise generator's state.

        When the state dict carries a generator state and this optimizer was
        built without a generator, a CPU ``torch.Generator`` is created to hold
        it, so the resumed noise continues the saved stream exactly instead of
        silently switching to torch's global generator. A state that a CPU
        generator cannot take (one saved from a CUDA generator) raises
        ``ValueError``: pass a generator of that device to the constructor.
        """
        state_dict = dict(state_dict)
        gen_state = state_dict.pop("generator_state", None)
        generator = self.generator
        if gen_state is not None:
            if generator is None:
                generator = torch.Generator()
            try:
                generator.set_state(gen_state)
            except RuntimeError as err:
                raise ValueError("state_dict['generator_state'] does not fit a CPU generator; "
                                 "build the optimizer with a generator of the device it was "
                                 "saved from") from err
        super().load_state_dict(state_dict)
        self.generator = generator


__all__ = ["DivergenceError", "StochasticGradientMCMC", "check_number", "check_common"]
