"""python-control interoperability (the optional ``control`` extra).

* :func:`to_control`: an sdtrack plant as a ``control.NonlinearIOSystem`` (states and inputs
  named as in sdtrack, outputs the flat output ``z``).
* :class:`FlatsysPlant`: a ``control.flatsys.FlatSystem`` (its ``forward``/``reverse`` maps
  and its dynamics) as an sdtrack plant, so that the SD law, CT+Hold and the convergence
  measurements drive it. The system must be of the paper's class (1): name the states the
  input acts on (``actuated``) and the order ``r`` of the flat output.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.model.plants.base import FlatPlant


def _control():
    try:
        import control
    except ImportError:  # pragma: no cover - exercised only without the extra
        raise ParameterError(
            "python-control is not installed: pip install 'sdtrack[control]'"
        ) from None
    return control


def to_control(plant: FlatPlant, name: str | None = None) -> Any:
    """``plant`` as a ``control.NonlinearIOSystem``."""
    ct = _control()

    def updfcn(t, x, u, params=None):
        return plant.dynamics(np.asarray(x, float), np.asarray(u, float))

    def outfcn(t, x, u, params=None):
        return plant.flat_output(np.asarray(x, float))[0]

    return ct.NonlinearIOSystem(updfcn, outfcn, inputs=list(plant.input_names),
                                states=list(plant.state_names),
                                outputs=[f"z{i + 1}" for i in range(plant.n_inputs)],
                                name=name or plant.name)


class FlatsysPlant(FlatPlant):
    """A ``control.flatsys.FlatSystem`` as an sdtrack plant.

    Parameters
    ----------
    system : control.flatsys.FlatSystem
        With ``forward(x, u)``, ``reverse(zflag)`` and dynamics (``updfcn``).
    actuated : sequence of int
        The states the input acts on (the rows of ``g1`` in eq. 1).
    flat_order : int
        ``r``: the state needs ``z ... z^(r-1)``.
    name : str, optional
    """

    def __init__(self, system: Any, actuated: tuple[int, ...], flat_order: int,
                 name: str | None = None) -> None:
        _control()
        self.system = system
        self.name = name or getattr(system, "name", None) or "flatsys"
        self.state_names = tuple(system.state_labels)
        self.input_names = tuple(system.input_labels)
        self.actuated = tuple(int(i) for i in actuated)
        if len(self.actuated) != self.n_inputs or not all(
                0 <= i < self.n_states for i in self.actuated):
            raise ParameterError(f"actuated must name {self.n_inputs} distinct state indices "
                                 f"in [0, {self.n_states}), got {actuated!r}")
        if not isinstance(flat_order, int) or flat_order < 1:
            raise ParameterError(f"flat_order must be an integer >= 1, got {flat_order!r}")
        self.flat_order = flat_order

    def _each(self, fn, *arrays, out_shape):
        arrays = [np.asarray(a, float) for a in arrays]
        batch = np.broadcast_shapes(*(a.shape[: a.ndim - k] for a, k in
                                      zip(arrays, self._core, strict=True)))
        out = np.empty((*batch, *out_shape))
        for idx in np.ndindex(*batch):
            out[idx] = fn(*(np.broadcast_to(a, (*batch, *a.shape[a.ndim - k:]))[idx]
                            for a, k in zip(arrays, self._core, strict=True)))
        return out

    def f(self, x):
        self._core = (1,)
        zero = np.zeros(self.n_inputs)
        return self._each(lambda xi: self.system.dynamics(0.0, xi, zero), x,
                          out_shape=(self.n_states,))

    def g1(self, x):
        self._core = (1,)
        p = self.n_inputs
        rows = list(self.actuated)

        def one(xi):
            f0 = self.system.dynamics(0.0, xi, np.zeros(p))
            cols = [self.system.dynamics(0.0, xi, e)[rows] - f0[rows] for e in np.eye(p)]
            return np.stack(cols, axis=-1)

        return self._each(one, x, out_shape=(p, p))

    def flat_output(self, x):
        self._core = (1,)
        r = self.flat_order

        def one(xi):
            zflag = self.system.forward(xi, np.zeros(self.n_inputs))
            return np.stack([np.asarray(z, float)[:r] for z in zflag], axis=-1)

        return self._each(one, x, out_shape=(r, self.n_inputs))

    def _reverse(self, flag):
        r = self.flat_order
        flag = np.asarray(flag, float)
        if flag.shape[0] < r + 1:
            flag = np.concatenate([flag, np.zeros((r + 1 - flag.shape[0], flag.shape[1]))])
        return self.system.reverse([flag[:, j] for j in range(flag.shape[1])])

    def beta(self, flag, check=True):
        self._core = (2,)
        return self._each(lambda fl: self._reverse(fl)[0], flag, out_shape=(self.n_states,))

    def alpha(self, flag, check=True):
        self._core = (2,)
        return self._each(lambda fl: self._reverse(fl)[1], flag, out_shape=(self.n_inputs,))

    def __repr__(self) -> str:
        return f"FlatsysPlant({self.name!r})"
