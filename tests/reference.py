"""Independent references: scipy's Radau on the same vector fields."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp


def radau(rate, x0, t_eval, rtol=1e-10, atol=1e-13):
    f = jax.jit(rate)
    jac = jax.jit(jax.jacfwd(rate))
    sol = solve_ivp(
        lambda t, x: np.asarray(f(jnp.asarray(x))),
        (float(t_eval[0]), float(t_eval[-1])),
        np.asarray(x0, dtype=float),
        method="Radau",
        rtol=rtol,
        atol=atol,
        jac=lambda t, x: np.asarray(jac(jnp.asarray(x))),
        t_eval=np.asarray(t_eval),
    )
    assert sol.status == 0, sol.message
    return sol.y.T
