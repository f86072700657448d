"""Python reference of the controller step: the same CasADi Functions the FMU's C is generated
from, called in the same order with the same state handling as controller/fmu/model.c.

    ref = ControllerReference()             # params.toml + arbitration.toml
    y0 = ref.initialize(inputs)             # dict of input values at t0 -> outputs
    y = ref.step(inputs, dt)                # one communication step -> outputs (dict)

Scheduling (as in model.c): the MPC runs at the first step and whenever at least ``Ts_mpc`` has
passed since its last run (it then works with the period max(Ts_mpc, dt)); every other step is
the 1 kHz LoHA loop, which only recomputes T_loha and T_assist from the fresh theta, omega.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from controller import fuzzy, step
from controller.params import PARAMS_FILE, load_params, lower_bound, upper_bound

#: outputs of one step: the post Function's, plus the solver's iteration count
STEP_OUTPUTS = step.OUTPUT_NAMES + ("mpc_iterations",)


class ControllerReference:
    def __init__(
        self,
        params_file: Path | str = PARAMS_FILE,
        arbitration_file: Path | str = fuzzy.ARBITRATION_FILE,
        functions: step.ControllerFunctions | None = None,
    ) -> None:
        self.params = load_params(params_file)
        self.fn = functions or step.build(self.params, fuzzy.load_arbitration(arbitration_file))
        self.input_names = step.input_names(self.params.N)
        self.p = np.array([self.params.values[n] for n in step.PARAM_NAMES], dtype=float)
        self.s = np.zeros(step.StateLayout(self.params.N).size)
        self.last_qp: dict | None = None
        self._y = np.zeros(len(step.OUTPUT_NAMES))
        self._iterations = 0.0
        self._since_mpc = math.inf  # time since the last MPC step (inf: none yet)

    def set_parameter(self, name: str, value: float) -> None:
        """Change a model or tunable parameter (as the FMU's fmi2SetReal would)."""
        if name not in step.PARAM_NAMES:
            raise KeyError(f"unknown controller parameter {name!r}")
        lo, hi = lower_bound(name), upper_bound(name)
        if not (math.isfinite(value) and lo <= value <= hi):  # the FMU's min/max
            raise ValueError(
                f"controller parameter {name} = {value} refused: outside [{lo:g}, {hi:g}]"
            )
        self.p[step.PARAM_NAMES.index(name)] = float(value)

    def _u(self, inputs: Mapping[str, float]) -> np.ndarray:
        missing = [n for n in self.input_names if n not in inputs]
        if missing:
            raise KeyError(f"controller inputs missing: {missing}")
        u = np.array([float(inputs[n]) for n in self.input_names])
        if not np.all(np.isfinite(u)):
            bad = [n for n, x in zip(self.input_names, u, strict=True) if not np.isfinite(x)]
            raise ValueError(f"controller inputs not finite: {bad}")
        return u

    def initialize(self, inputs: Mapping[str, float]) -> dict[str, float]:
        y, s = self.fn.init(self._u(inputs), self.p)
        self.s = np.array(s, dtype=float).ravel()
        self._y = np.array(y, dtype=float).ravel()
        self._iterations = 0.0
        self._since_mpc = math.inf
        return self._outputs()

    def _outputs(self) -> dict[str, float]:
        out = dict(zip(step.OUTPUT_NAMES, self._y, strict=True))
        out["mpc_iterations"] = self._iterations
        return out

    def mpc_due(self) -> bool:
        """True when the next :meth:`step` runs the MPC (else only the LoHA loop)."""
        ts = self.params.Ts_mpc
        return self._since_mpc >= ts * (1.0 - 1e-9)

    def step(self, inputs: Mapping[str, float], dt: float) -> dict[str, float]:
        u = self._u(inputs)
        if self.mpc_due():
            self._mpc_step(u, max(self.params.Ts_mpc, dt))
            self._since_mpc = 0.0
        else:
            self._y = np.array(self.fn.loha(u, self.p, self._y), dtype=float).ravel()
        self._since_mpc += dt
        return self._outputs()

    def _mpc_step(self, u: np.ndarray, dt: float) -> None:
        qp_in = self.fn.pre(u=u, dt=dt, p=self.p, s=self.s)
        sol = self.fn.qp(
            h=qp_in["h"], g=qp_in["g"], a=self._a(), lba=qp_in["lba"], uba=qp_in["uba"],
            lbx=qp_in["lbx"], ubx=qp_in["ubx"], x0=qp_in["x0"],
        )
        stats = self.fn.qp.stats()
        self.last_qp = {"in": qp_in, "sol": sol, "stats": stats}
        res = self.fn.post(
            u=u, dt=dt, p=self.p, s=self.s, aux=qp_in["aux"], U=sol["x"],
            qp_ok=1.0 if stats["success"] else 0.0,
        )
        self.s = np.array(res["s_next"], dtype=float).ravel()
        self._y = np.array(res["y"], dtype=float).ravel()
        self._iterations = float(stats["iter_count"])

    def _a(self) -> np.ndarray:
        return step.rate_matrix(self.params.N)
