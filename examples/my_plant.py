"""Bring your own flat plant: a unicycle whose speed has a first-order lag (a drag term),
x3' = -x3 / tau + u1, in ~30 lines, then the paper's controller, its CT+Hold baseline and
the measured orders. Run: python examples/my_plant.py
"""

from dataclasses import dataclass

import numpy as np

from sdtrack.model.plants import FlatPlant


@dataclass(frozen=True)
class DraggedUnicycle(FlatPlant):
    name = "dragged_unicycle"
    state_names = ("x1", "x2", "x3", "x4")
    input_names = ("u1", "u2")
    flat_order = 2  # the state needs z, z'; the input needs z''
    actuated = (2, 3)  # u acts on x3, x4 through g1 = I
    angles = (3,)
    tau: float = 2.0  # s, speed lag (a parameter: a dataclass field)

    def f(self, x):
        v, th = x[..., 2], x[..., 3]
        return np.stack([v * np.cos(th), v * np.sin(th), -v / self.tau, 0 * v], axis=-1)

    def g1(self, x):
        return np.broadcast_to(np.eye(2), (*x.shape[:-1], 2, 2))

    def flat_output(self, x):  # [z, z'] from the state
        v, th = x[..., 2], x[..., 3]
        return np.stack([x[..., :2], np.stack([v * np.cos(th), v * np.sin(th)], -1)], -2)

    def beta(self, flag, check=True):  # x from [z, z']
        dz = flag[..., 1, :]
        return np.stack([flag[..., 0, 0], flag[..., 0, 1], np.hypot(dz[..., 0], dz[..., 1]),
                         np.arctan2(dz[..., 1], dz[..., 0])], -1)

    def alpha(self, flag, check=True):  # u from [z, z', z'']
        dz, ddz = flag[..., 1, :], flag[..., 2, :]
        v = np.hypot(dz[..., 0], dz[..., 1])
        along = (dz * ddz).sum(-1) / v
        turn = (dz[..., 0] * ddz[..., 1] - dz[..., 1] * ddz[..., 0]) / v**2
        return np.stack([along + v / self.tau, turn], -1)


if __name__ == "__main__":
    from sdtrack.laws.flat import FlatCTHold, FlatEstimatorPredictor
    from sdtrack.model.references import FigureEight
    from sdtrack.run.simulate import simulate

    plant, ref = DraggedUnicycle(), FigureEight(size=20.0, angular_rate=0.4)
    x0 = plant.beta(ref.derivatives(0.0)[:2][None])[0] + [1.0, -1.0, 0.0, 0.0]
    for law in (FlatEstimatorPredictor(gains=(9.0, 6.0)), FlatCTHold(gains=(9.0, 6.0))):
        res = simulate(law, ref, x0, 0.05, 10.0, plant=plant)
        print(f"{law.name:7s} T = 50 ms: steady-state error "
              f"{float(res.metrics(5.0)['max_error_after_2s_m']):.4f} m")
