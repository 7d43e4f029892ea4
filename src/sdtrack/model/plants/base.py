"""Plants sdtrack can simulate and control: differentially flat, input-affine systems.

The class of the paper (Section II, eq. 1)::

    x' = f(x) + G(x) u,      G(x) = [g1(x); 0]  (rows of the actuated states only),

``g1(x)`` square and invertible, with a flat output ``z = h(x)`` of the input's dimension and
maps ``x = beta(z, ..., z^(r-1))``, ``u = alpha(z, ..., z^(r))`` (eq. 2). A plant subclasses
:class:`FlatPlant` and declares ``state_names``, ``input_names``, ``flat_order`` ``r``,
``actuated`` (the states ``g1`` acts on), ``position_states`` (the states that are the
position, default ``(0, 1)``) and ``flat_dim`` ``m`` (the flat output's dimension, equal to
the number of inputs in the class (1)). Its maps are written **once**, against the backend
``xp``, on component tuples:

* ``vector_field(xp)``: ``f(x) + G(x) u`` (eq. 1);
* ``flat_flag(xp, x)``: the flag ``[z, z', ..., z^(r-1)]``, which depends on the state only;
* ``state_from_flag(xp, flag)`` and ``input_from_flag(xp, flag)``: ``beta`` and ``alpha``
  (eq. 2);
* ``input_gain(xp, x)`` where ``g1`` is diagonal (``diagonal_input_gain``);
* optionally an exact zero-order-hold step (``zoh_step``); without one, each hold interval
  is ``hold_substeps`` fixed RK4 steps, per loop.

The numpy maps on arrays with a trailing component axis (``f``, ``g1``, ``dynamics``,
``flat_output`` of shape ``(..., r, m)``, ``beta`` on ``(..., r, m)``, ``alpha`` on
``(..., r+1, m)``) are derived: the ``xp`` maps evaluated on the float64 numpy backend
:data:`sdtrack.ir.FLOAT64` on the components of the arrays, so the two cannot drift
apart. A plant may instead give the numpy maps alone (a user's plant file may): it then runs
on numpy only, and the laws that need an ``xp`` map refuse it
(:mod:`sdtrack.model.plants.capabilities`).

Plants are frozen dataclasses: their parameters are fields, compared and hashed by value,
and enter compiled programs through ``xp.parameter`` as runtime data.

Everything else (the RK estimators' vector field, the linearizing law, dense output, export
to python-control) follows from these. See ``docs/bring_your_own_plant.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sdtrack.errors import ParameterError


@runtime_checkable
class FlatSystem(Protocol):
    """What the simulator and the laws use of a plant."""

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    flat_order: int
    actuated: tuple[int, ...]
    position_states: tuple[int, ...]
    speed_index: int

    @property
    def n_states(self) -> int: ...

    @property
    def n_inputs(self) -> int: ...

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]: ...

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple] | None: ...

    def hold(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple]: ...

    def f(self, x: np.ndarray) -> np.ndarray: ...

    def g1(self, x: np.ndarray) -> np.ndarray: ...

    def flat_output(self, x: np.ndarray) -> np.ndarray: ...

    def beta(self, flag: np.ndarray) -> np.ndarray: ...

    def alpha(self, flag: np.ndarray) -> np.ndarray: ...


class FlatPlant:
    """Base class of input-affine flat plants (see the module docstring).

    Attributes
    ----------
    name : str
    state_names, input_names : tuple of str
    state_labels, input_labels : tuple of str
        Axis labels for plots (default: the names).
    flat_order : int
        ``r``: ``beta`` needs ``z ... z^(r-1)``, ``alpha`` needs ``z ... z^(r)``.
    actuated : tuple of int
        The states ``g1`` acts on (``G`` is zero elsewhere).
    position_states : tuple of int
        The states that are the position compared with the reference ``z_d`` (the metrics,
        plots and results read them; default ``(0, 1)``).
    flat_dim : int
        ``m``, the flat output's dimension: the number of inputs for the class (1)
        (:func:`check_dimensions` checks it).
    speed_index, heading_index : int
        The states reported as the speed (``min_speed``, plots) and the heading (plots).
    angles : tuple of int
        States that are angles: their differences are wrapped into (-pi, pi].
    hold_substeps : int
        RK4 steps per hold interval when there is no exact step (see :meth:`hold`).
    identity_input_gain : bool
        True when the actuated states obey ``x_a' = u`` (``g1 = I``, no drift on them): the
        averaging law (11) is then exact from the steering polynomial's endpoint states.
    diagonal_input_gain : bool
        True when the actuated states obey ``x_a,j' = g_j(x) u_j`` (``g1`` diagonal, no drift
        on them) and :meth:`input_gain` gives the ``g_j``: (11) then needs only ``int g_j``
        along the steering polynomial (a fixed Gauss rule in the compiled law).
    """

    name = "plant"
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    flat_order = 2
    actuated: tuple[int, ...] = ()
    angles: tuple[int, ...] = ()
    position_states: tuple[int, ...] = (0, 1)
    flat_dim = 2
    speed_index = 2  # the state reported as "speed" (min_speed metric, plots)
    heading_index = 3
    hold_substeps = 16
    identity_input_gain = False  # True when the actuated states obey x_a' = u exactly
    diagonal_input_gain = False  # True when x_a,j' = g_j(x) u_j (see input_gain)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    @property
    def state_labels(self) -> tuple[str, ...]:
        return self.state_names

    @property
    def input_labels(self) -> tuple[str, ...]:
        return self.input_names

    # ---- the numpy maps, derived from the xp maps ------------------------------------------
    # A plant that writes its maps against xp gets these from them (evaluated on FLOAT64);
    # a plant defined on numpy arrays only overrides them instead.

    def gives(self, method: str) -> bool:
        """Whether the plant's class writes ``method`` itself (overrides the default here)."""
        return getattr(type(self), method) is not getattr(FlatPlant, method)

    def _numpy_only(self, method: str, needs: str) -> NotImplementedError:
        return NotImplementedError(f"plant {self.name!r} gives neither {method} on numpy "
                                   f"arrays nor {needs} written against xp")

    def f(self, x: np.ndarray) -> np.ndarray:
        """The drift ``f(x)`` of eq. (1), shape ``(..., n)``: ``vector_field`` at ``u = 0``."""
        if not self.gives("vector_field"):
            raise self._numpy_only("f(x)", "vector_field(xp)")
        from sdtrack.ir import FLOAT64

        x = np.asarray(x, dtype=float)
        zero = np.zeros(x.shape[:-1])
        out = self.vector_field(FLOAT64)(_components(x), (zero,) * self.n_inputs)
        return _stack(out, x.shape[:-1])

    def g1(self, x: np.ndarray) -> np.ndarray:
        """``g1(x)`` of eq. (1) on the actuated states, shape ``(..., p, p)``: the identity
        (``identity_input_gain``), the diagonal :meth:`input_gain` (``diagonal_input_gain``),
        else the columns ``vector_field(x, e_j) - vector_field(x, 0)`` on the actuated rows
        (exact for the affine (1) up to the rounding of the drift)."""
        from sdtrack.ir import FLOAT64

        x = np.asarray(x, dtype=float)
        lead, p = x.shape[:-1], self.n_inputs
        if self.identity_input_gain:
            return np.broadcast_to(np.eye(p), (*lead, p, p))
        if self.diagonal_input_gain and self.gives("input_gain"):
            diag = _stack(self.input_gain(FLOAT64, _components(x)), lead)
            return diag[..., :, None] * np.eye(p)
        if not self.gives("vector_field"):
            raise self._numpy_only("g1(x)", "vector_field(xp)")
        return self.field_g1(x)

    def field_g1(self, x: np.ndarray) -> np.ndarray:
        """``g1(x)`` read off the dynamics (1), shape ``(..., p, p)``: the columns
        ``dynamics(x, e_j) - dynamics(x, 0)`` on the actuated rows (exact for the affine (1)
        up to the rounding of the drift). What a declared ``input_gain`` is checked
        against."""
        x = np.asarray(x, dtype=float)
        lead, p = x.shape[:-1], self.n_inputs
        rows = list(self.actuated)
        drift = self.dynamics(x, np.zeros((*lead, p)))[..., rows]
        cols = [self.dynamics(x, np.broadcast_to(np.eye(p)[j], (*lead, p)))[..., rows] - drift
                for j in range(p)]
        return np.stack(cols, axis=-1)

    def flat_output(self, x: np.ndarray) -> np.ndarray:
        """The flag ``[z, ..., z^(r-1)]`` of the state (eq. 2 read backwards), shape
        ``(..., r, m)``: :meth:`flat_flag` on arrays."""
        if not self.gives("flat_flag"):
            raise self._numpy_only("flat_output(x)", "flat_flag(xp, x)")
        from sdtrack.ir import FLOAT64

        x = np.asarray(x, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            flag = self.flat_flag(FLOAT64, _components(x))
        return np.stack([_stack(row, x.shape[:-1]) for row in flag], axis=-2)

    def beta(self, flag: np.ndarray, check: bool = True) -> np.ndarray:
        """``x = beta(z, ..., z^(r-1))`` (eq. 2) from a flag ``(..., >= r, m)`` (its first
        ``r`` rows): :meth:`state_from_flag` on arrays. ``check``: :meth:`check_flag`
        first."""
        if not self.gives("state_from_flag"):
            raise self._numpy_only("beta(flag)", "state_from_flag(xp, flag)")
        from sdtrack.ir import FLOAT64

        flag = np.asarray(flag, dtype=float)[..., : self.flat_order, :]
        if check:
            self.check_flag(flag, "beta")
        with np.errstate(divide="ignore", invalid="ignore"):
            x = self.state_from_flag(FLOAT64, _flag_components(flag))
        return _stack(x, flag.shape[:-2])

    def alpha(self, flag: np.ndarray, check: bool = True) -> np.ndarray:
        """``u = alpha(z, ..., z^(r))`` (eq. 2) from a flag ``(..., r+1, m)``:
        :meth:`input_from_flag` on arrays. ``check``: :meth:`check_flag` first."""
        if not self.gives("input_from_flag"):
            raise self._numpy_only("alpha(flag)", "input_from_flag(xp, flag)")
        from sdtrack.ir import FLOAT64

        flag = np.asarray(flag, dtype=float)
        if check:
            self.check_flag(flag, "alpha")
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.input_from_flag(FLOAT64, _flag_components(flag))
        return _stack(u, flag.shape[:-2])

    def check_flag(self, flag: np.ndarray, what: str) -> None:
        """Raise :class:`~sdtrack.errors.SingularFlatOutputError` where ``flag`` (``(..., k,
        m)``) lies outside the domain of the flatness maps (2), naming ``what`` and the
        index; the default checks nothing (the unicycle's maps (26) need ``|z'| > 0``)."""

    # ---- derived -------------------------------------------------------------------------

    def G(self, x: np.ndarray) -> np.ndarray:
        """``G(x) = [g1(x); 0]`` placed on the actuated rows, shape ``(..., n, p)``."""
        x = np.asarray(x, dtype=float)
        g = np.zeros((*x.shape[:-1], self.n_states, self.n_inputs))
        g[..., list(self.actuated), :] = self.g1(x)
        return g

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``f(x) + G(x) u`` (eq. 1) on arrays: :meth:`vector_field` on arrays where the plant
        writes it against ``xp``, else from the numpy ``f`` and ``g1``."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if self.gives("vector_field"):
            from sdtrack.ir import FLOAT64

            lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
            return _stack(self.vector_field(FLOAT64)(_components(x), _components(u)), lead)
        dx = np.array(self.f(x), dtype=float, copy=True)
        dx[..., list(self.actuated)] += np.einsum("...ij,...j->...i", self.g1(x), u)
        return dx

    def linearizing_input(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The endogenous linearizing feedback: the ``u`` that gives ``z^(r) = v`` at ``x``,
        ``alpha(flat_output(x), v)``."""
        flag = self.flat_output(x)
        v = np.broadcast_to(np.asarray(v, dtype=float), flag.shape[:-2] + flag.shape[-1:])
        return self.alpha(np.concatenate([flag, v[..., None, :]], axis=-2))

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """Eq. (1) as a function of component tuples.

        This default wraps :meth:`dynamics` and works on the float64 numpy backend only. A
        plant that writes it against ``xp`` (``xp.sin``, ``xp.cos``, operators, plant
        parameters through ``xp.parameter``) gets compiled hold steps, and its RK
        estimators can be traced (compiled laws, fixed point)."""
        if getattr(xp, "name", "") != "float64":
            raise ParameterError(f"plant {self.name!r} defines its dynamics on numpy arrays "
                                 "only; write vector_field(xp) against xp to compile it")

        def field(x, u):
            xa = np.stack(np.broadcast_arrays(*x), axis=-1)
            ua = np.stack(np.broadcast_arrays(*u), axis=-1)
            dx = self.dynamics(xa, ua)
            return tuple(dx[..., j] for j in range(self.n_states))

        return field

    def flat_flag(self, xp: Any, x: tuple) -> tuple:
        """The flag ``[z, ..., z^(r-1)]`` of the state as nested tuples ``flag[j][m]``,
        written against ``xp`` (eq. 2 read backwards). Optional: with it and
        :meth:`state_from_flag`, a plant whose actuated states obey ``x_a' = u``
        (``identity_input_gain``) runs the general SD law compiled and in fixed point."""
        raise ParameterError(f"plant {self.name!r} gives its flatness maps on numpy arrays "
                             "only (no flat_flag(xp, x))")

    def state_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``x = beta(flag)`` (eq. 2) on nested tuples, written against ``xp``; see
        :meth:`flat_flag`."""
        raise ParameterError(f"plant {self.name!r} gives its flatness maps on numpy arrays "
                             "only (no state_from_flag(xp, flag))")

    def input_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``u = alpha(flag)`` (eq. 2) from ``[z, ..., z^(r)]`` on nested tuples, written
        against ``xp``, every output cast to its input signal; see :meth:`flat_flag`."""
        raise ParameterError(f"plant {self.name!r} gives its flatness maps on numpy arrays "
                             "only (no input_from_flag(xp, flag))")

    def input_gain(self, xp: Any, x: tuple) -> tuple:
        """The diagonal ``(g_1(x), ..., g_p(x))`` of ``g1(x)`` on the actuated states, written
        against ``xp`` (the float ``1.0`` where ``g_j = 1``), for a plant with
        ``diagonal_input_gain``: with :meth:`flat_flag` and :meth:`state_from_flag` it runs
        the general SD law compiled and in fixed point
        (:class:`~sdtrack.laws.flat.QuadratureSD`)."""
        raise ParameterError(f"plant {self.name!r} gives no diagonal input gain "
                             "(no input_gain(xp, x))")

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple] | None:
        """The exact solution over a hold interval, where a closed form exists (None here)."""
        return None

    def hold(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """The state after holding ``u`` for ``tau``: :meth:`zoh_step` where it exists, else
        ``hold_substeps`` classical RK4 steps of :meth:`vector_field` (fixed step, per loop:
        a loop's result does not depend on the batch it is in).

        Accuracy of the RK4 hold: local error ``O((tau / hold_substeps)^5)``; for the shipped
        plants at ``tau <= 30 ms`` it agrees with DOP853 at ``rtol = 1e-13`` to better than
        ``1e-10`` (``tests/test_engine.py``)."""
        exact = self.zoh_step(xp)
        if exact is not None:
            return exact
        f = self.vector_field(xp)
        m = self.hold_substeps
        n = self.n_states

        def step(x, u, tau):
            h = tau * (1.0 / m)
            for _ in range(m):
                k1 = f(x, u)
                k2 = f(tuple(x[j] + 0.5 * h * k1[j] for j in range(n)), u)
                k3 = f(tuple(x[j] + 0.5 * h * k2[j] for j in range(n)), u)
                k4 = f(tuple(x[j] + h * k3[j] for j in range(n)), u)
                x = tuple(x[j] + h * (1.0 / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                          for j in range(n))
            return x

        return xp.function(step)

    def hold_step(self) -> Callable[[tuple, tuple, float], tuple]:
        """:meth:`hold` on float64 numpy arrays."""
        from sdtrack.ir import FLOAT64

        return self.hold(FLOAT64)

    def dop853_step(self, x: np.ndarray, u: np.ndarray, tau: float, rtol: float = 1e-13,
                    atol: float = 1e-13) -> np.ndarray:
        """A tolerance-controlled reference for the hold step (DOP853, each loop on its own):
        ``x (B, n)``, ``u (B, p)`` -> ``(B, n)``. For accuracy checks, not for simulation."""
        from scipy.integrate import solve_ivp

        x = np.atleast_2d(np.asarray(x, dtype=float))
        u = np.broadcast_to(np.asarray(u, dtype=float), (x.shape[0], self.n_inputs))
        out = np.empty_like(x)
        for i in range(x.shape[0]):
            sol = solve_ivp(lambda _, s, ui=u[i]: self.dynamics(s, ui), (0.0, float(tau)), x[i],
                            method="DOP853", rtol=rtol, atol=atol)
            out[i] = sol.y[:, -1]
        return out

    def intersample(self, x: np.ndarray, u: np.ndarray, taus: np.ndarray) -> np.ndarray:
        """Dense output: states at ``taus`` after ``x`` with ``u`` held, ``(..., M, n)``."""
        x = np.asarray(x, dtype=float)
        step = self.hold_step()
        out = []
        for tau in np.asarray(taus, dtype=float):
            if tau == 0:
                out.append(x)
                continue
            s = step(tuple(np.moveaxis(x, -1, 0)), tuple(np.moveaxis(np.asarray(u, float), -1,
                                                                     0)), tau)
            out.append(np.stack(np.broadcast_arrays(*s), axis=-1))
        return np.stack(out, axis=-2)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _components(a: np.ndarray) -> tuple[np.ndarray, ...]:
    """The components ``a[..., j]`` of an array with a trailing component axis."""
    return tuple(a[..., j] for j in range(a.shape[-1]))


def _flag_components(flag: np.ndarray) -> tuple[tuple[np.ndarray, ...], ...]:
    """A flag ``(..., k, m)`` as the nested tuples ``flag[j][c]`` the ``xp`` maps take."""
    return tuple(tuple(flag[..., j, c] for c in range(flag.shape[-1]))
                 for j in range(flag.shape[-2]))


def _stack(values: Any, lead: tuple[int, ...]) -> np.ndarray:
    """Component values (arrays or plain numbers) as one array ``(*lead, len(values))``."""
    return np.stack([np.broadcast_to(np.asarray(v, dtype=float), lead) for v in values],
                    axis=-1)


def check_dimensions(plant: FlatPlant) -> None:
    """Check the declared dimensions of ``plant`` against each other: ``flat_dim`` equals the
    number of inputs (the class (1): ``g1`` is square, ``z`` of the input's dimension),
    ``position_states`` are ``flat_dim`` distinct state indices (the position is the flat
    output's first row, compared with the planar reference ``z_d``), and ``actuated`` has
    one state per input.

    Raises
    ------
    ParameterError
        Naming the plant and the attribute.
    """
    name, n, p = plant.name, plant.n_states, plant.n_inputs
    if plant.flat_dim != p:
        raise ParameterError(f"plant {name!r}: flat_dim = {plant.flat_dim!r} must equal the "
                             f"number of inputs {p} (the class (1): z has the input's "
                             "dimension)")
    pos = tuple(plant.position_states)
    if (len(pos) != plant.flat_dim or len(set(pos)) != len(pos)
            or not all(isinstance(i, int) and 0 <= i < n for i in pos)):
        raise ParameterError(f"plant {name!r}: position_states must be {plant.flat_dim} "
                             f"distinct state indices in [0, {n}), got {pos!r}")
    if len(plant.actuated) != p:
        raise ParameterError(f"plant {name!r}: actuated must name one state per input "
                             f"({p}), got {tuple(plant.actuated)!r}")
