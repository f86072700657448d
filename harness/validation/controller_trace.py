"""The SharedController FMU driven open loop on the synthetic validation trajectory, with every
input and output recorded: the material the independent checks (arbitration, MPC QP) recompute
step by step with their own implementations.

Row k of ``u`` holds the inputs set at t_k; row k + 1 of ``y`` the outputs after the step from
t_k (computed from ``u[k]`` and the FMU's state after step k - 1); row 0 of ``y`` the outputs
after initialization.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class ControllerTrace:
    t: np.ndarray  # t_k, k = 0..n
    u: dict[str, np.ndarray]  # inputs at t_k (n + 1 rows; the last one is not stepped)
    y: dict[str, np.ndarray]  # outputs after the step ending at t_k
    params: dict[str, float]  # the FMU's parameter start values
    h: float  # communication step (s)
    N: int  # MPC horizon (kappa_preview inputs)
    Ts: float  # MPC prediction step (s)
    every: int = 1  # MPC (and arbitration) every this many communication steps

    @property
    def mpc_steps(self) -> range:
        """k of the steps that ran the MPC and the arbitration (from t_k, outputs in k + 1);
        the steps between are the 1 kHz LoHA loop, which holds their outputs."""
        return range(0, len(self.t) - 1, self.every)

    @property
    def dt_mpc(self) -> float:
        return self.every * self.h


def record_controller(path: Path, t_end: float = 9.0) -> ControllerTrace:
    from harness.validation.common import DirectFmu
    from harness.validation.controller import controller_inputs

    fmu = DirectFmu(path)
    try:
        md = fmu.md
        h = float(md.defaultExperiment.stepSize)
        consts = {v.name: float(v.start) for v in md.modelVariables
                  if v.start is not None and v.type == "Real"
                  and (v.causality == "parameter" or v.variability == "constant")}
        consts.update({v.name: float(v.start) for v in md.modelVariables
                       if v.start is not None and v.causality == "parameter"
                       and v.type != "Real"})
        names = list(fmu.inputs)
        outs = [n for n in fmu.outputs]
        n = int(round(t_end / h))
        t = np.arange(n + 1) * h
        U = np.empty((n + 1, len(names)))
        Y = np.empty((n + 1, len(outs)))
        u0 = controller_inputs(0.0, names)
        fmu.initialize(u0)
        Y[0] = fmu.get(outs)
        for k in range(n + 1):
            u = controller_inputs(float(t[k]), names)
            U[k] = [u[c] for c in names]
            if k == n:
                break
            fmu.set(u)
            fmu.fmu.doStep(currentCommunicationPoint=float(t[k]), communicationStepSize=h)
            Y[k + 1] = fmu.get(outs)
    finally:
        fmu.close()
    n_prev = sum(1 for c in names if c.startswith("kappa_preview_"))
    # the FMU runs the MPC at its first step and then every Ts_mpc (>= h; FMUs without an
    # inner loop run it every step)
    every = max(int(round(consts.get("Ts_mpc", h) / h)), 1)
    return ControllerTrace(t=t, u={c: U[:, i] for i, c in enumerate(names)},
                           y={c: Y[:, i] for i, c in enumerate(outs)}, params=consts, h=h,
                           N=n_prev, Ts=float(consts["Ts"]), every=every)
