"""Admissible gains by construction: a smooth map from free parameters θ to gains.

Every image of the map satisfies, with a relative margin m (default 2 %):

* (A1) and ε > δ:  P = k1 k2 = (1 − m) P_max σ(θ_P), where P_max is the smaller of a3/a2 (A1)
  and the product at which ε(k1, k2) = δ (ε falls as k1 k2 grows; above it (A3) has no meaning);
* (A3):  k3 = (1 + m) B(k1, k2, δ) + softplus(θ3), B the bound of (A3) made sufficient (the largest
  right side over the interval, :func:`idapbc_jax.design.k3_bound_on`);
* kp = exp(θp) > 0, kv = exp(θv) > 0.

With k1 and k2 both free, k1 = exp(θ1) and k2 = P/k1. Any gain can be fixed: a fixed k1 (or k2)
leaves the other one as P/k1; a fixed k3 is kept and, because then (A3) constrains k1 k2, every
step is checked and shortened (halved) until it holds (:func:`satisfies`). Instead of δ the user
may ask for the q2 half-width θ on which Md ≻ 0: then P_max is the product at which ε = θ and B is
the largest right side of (A2) on [0, θ].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from idapbc_jax import GAIN_NAMES, Gains, Rig, epsilon, k3_lower_bound
from idapbc_jax.design import k3_bound_on

__all__ = ["GainConstraints", "GainMap", "constraint_margins", "satisfies", "k3_bound"]


class GainConstraints(NamedTuple):
    """What must hold: (A3) for ``delta``, or Md ≻ 0 on |q2 − π| ≤ ``halfwidth`` (if given)."""

    delta: float = 0.15
    halfwidth: float | None = None
    margin: float = 0.02


def _product_limit(rig: Rig, angle: float):
    """Largest k1 k2 with ε(k1, k2) > angle: r1/r2 < cos²(angle)."""
    a2, a3 = rig.a2, rig.a3
    return ((a2**2 + a3**2) * math.cos(angle) ** 2 - a2**2) / (a2 * a3)


def _limits(rig: Rig, c: GainConstraints):
    angle = c.delta if c.halfwidth is None else c.halfwidth
    return min(rig.a3 / rig.a2, _product_limit(rig, angle))


def k3_bound(rig: Rig, gains: Gains, c: GainConstraints):
    """B: (A3) bound for δ, or (A2) at the requested half-width."""
    if c.halfwidth is None:
        return k3_lower_bound(rig, gains, c.delta)
    return k3_bound_on(rig, gains, c.halfwidth)


def constraint_margins(rig: Rig, gains: Gains, c: GainConstraints) -> dict:
    """Margins (all > 0 when admissible): A1 = a3/a2 − k1k2, eps = ε − (δ or θ), A3 = k3 − B, kp, kv."""
    ang = c.delta if c.halfwidth is None else c.halfwidth
    eps = float(epsilon(rig, gains)) if float(gains.k1 * gains.k2) < float(rig.a3 / rig.a2) else float("nan")
    return {
        "A1": float(rig.a3 / rig.a2 - gains.k1 * gains.k2),
        "epsilon_minus_delta": eps - ang if math.isfinite(eps) else float("-inf"),
        "A3": float(gains.k3 - k3_bound(rig, gains, c)) if math.isfinite(eps) and eps > ang else float("-inf"),
        "kp": float(gains.kp),
        "kv": float(gains.kv),
    }


def satisfies(rig: Rig, gains: Gains, c: GainConstraints) -> bool:
    m = constraint_margins(rig, gains, c)
    return all(v > 0 for v in m.values())


def _logit(p):
    return math.log(p / (1 - p))


def _inv_softplus(y):
    return y + math.log(-math.expm1(-y))


@jax.tree_util.register_pytree_node_class
class GainMap:
    """θ (1-D array of the free gains' parameters) <-> Gains; see the module docstring.

    A pytree: the rig, the initial gains, the constraints' numbers and the product limit are its
    leaves, which gain is free or fixed its structure; so one compiled objective serves every rig
    and every initial gain of the same free gains (the checks run when it is built, not when JAX
    rebuilds it)."""

    def __init__(self, rig: Rig, initial: Gains, constraints: GainConstraints = GainConstraints(), fixed=()):
        fixed = tuple(fixed)
        for f in fixed:
            if f not in GAIN_NAMES:
                raise ValueError(f"unknown gain {f!r} to fix; the gains are {', '.join(GAIN_NAMES)}")
        if len(fixed) == len(GAIN_NAMES):
            raise ValueError("all gains are fixed: nothing to tune")
        if not satisfies(rig, initial, constraints):
            m = constraint_margins(rig, initial, constraints)
            bad = ", ".join(f"{k} (margin {v:.3g})" for k, v in m.items() if not v > 0)
            raise ValueError(f"the initial gains violate {bad}")
        self.rig, self.initial, self.c, self.fixed = rig, initial, constraints, fixed
        self.free = tuple(g for g in GAIN_NAMES if g not in fixed)
        self.pmax = (1.0 - constraints.margin) * _limits(rig, constraints)
        if initial.k1 * initial.k2 >= self.pmax:
            raise ValueError(
                f"initial k1*k2 = {initial.k1 * initial.k2:.4g} is within the {constraints.margin:.0%} margin of its limit"
            )
        b0 = float(k3_bound(rig, initial, constraints))
        if "k3" not in fixed and initial.k3 <= (1 + constraints.margin) * b0:
            raise ValueError(f"initial k3 = {initial.k3:.4g} is within the margin of its (A3) bound {b0:.4g}")

    def tree_flatten(self):
        return (self.rig, self.initial, self.c, self.pmax), (self.fixed, self.free)

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj.rig, obj.initial, obj.c, obj.pmax = children
        obj.fixed, obj.free = aux
        return obj

    # -- forward map
    def gains(self, theta) -> Gains:
        th = dict(zip(self.free, [theta[i] for i in range(len(self.free))]))
        g0 = self.initial
        both = "k1" in th and "k2" in th
        if both:
            k1 = jnp.exp(th["k1"])
            k2 = self.pmax * jax.nn.sigmoid(th["k2"]) / k1
        elif "k1" in th:
            k2 = g0.k2
            k1 = self.pmax * jax.nn.sigmoid(th["k1"]) / k2
        elif "k2" in th:
            k1 = g0.k1
            k2 = self.pmax * jax.nn.sigmoid(th["k2"]) / k1
        else:
            k1, k2 = g0.k1, g0.k2
        partial = Gains(k1=k1, k2=k2, k3=g0.k3, kp=g0.kp, kv=g0.kv)
        if "k3" in th:
            k3 = (1 + self.c.margin) * k3_bound(self.rig, partial, self.c) + jax.nn.softplus(th["k3"])
        else:
            k3 = g0.k3
        kp = jnp.exp(th["kp"]) if "kp" in th else g0.kp
        kv = jnp.exp(th["kv"]) if "kv" in th else g0.kv
        return Gains(k1=k1, k2=k2, k3=k3, kp=kp, kv=kv)

    # -- inverse at the initial gains
    def initial_theta(self) -> np.ndarray:
        g = self.initial
        out = []
        for name in self.free:
            if name == "k1":
                out.append(math.log(g.k1) if "k2" in self.free else _logit(g.k1 * g.k2 / self.pmax))
            elif name == "k2":
                out.append(_logit(g.k1 * g.k2 / self.pmax))
            elif name == "k3":
                out.append(_inv_softplus(g.k3 - (1 + self.c.margin) * float(k3_bound(self.rig, g, self.c))))
            else:
                out.append(math.log(getattr(g, name)))
        return np.array(out, dtype=float)
