"""``scmil check-fmu``'s checks: does a (foreign) vehicle FMU fit the harness's conventions?

Static: the archive checks (:mod:`harness.fmi.archive`; refusals are errors), FMPy's validator
and the other diagnostics as warnings, the port map's fit (:func:`~harness.fmi.portmap.bind`)
and its initial-state section, declared units (degrees where the map expects radians, with the
scale that fixes it), descriptions that mention SAE axes.

Dynamic (the FMU in its own worker process, through the map): speed held at 20 m/s by a
proportional Fx loop (after a pre-roll from the FMU's own start when the map says so), then a
small left steer (delta = +0.01 rad, ISO 8855) for 6 s; from the last 2 s:

- positive steering must turn left: yaw rate r > 0;
- psi must integrate r (d psi/dt / r = 1; about 57.3 = psi in degrees; -1 = psi or r mirrored);
- y must follow the heading (dy/dt against vx sin psi + vy cos psi; -1 = y mirrored, SAE J670);
- with ``[parameters]`` aliases ``m, lf, lr, Cf, Cr`` (+ the FMU's values), the steady yaw-rate
  gain r/delta against linear single-track theory v / (L + K v^2), K = m (lr Cr - lf Cf) /
  (L Cf Cr): a ratio near 1 passes (tolerance 25 %: the FMU may be nonlinear), near 1/57.3 means
  delta is taken in degrees, negative means the steer sign is mirrored.

A map that is mirrored as a whole (every lateral sign flipped consistently) cannot be told from
ISO by motion; the report says so and points at the descriptions and units.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.fmi.archive import check_archive
from harness.fmi.diagnostics import archive_warnings, dependency_warnings, unit_warnings
from harness.fmi.portmap import (
    PortMap,
    PortMapError,
    bind,
    declared_unit,
    identity_portmap,
    initial_plan,
    load_portmap,
)

DEG = math.pi / 180.0
V_TEST, DELTA, H = 20.0, 0.01, 1e-3


@dataclass
class Finding:
    level: str  # ok | warn | fail | skip
    topic: str
    text: str
    fix: str = ""


def _unit_fixes(pm: PortMap | None, md: Any) -> list[Finding]:
    out = []
    variables = {v.name: v for v in md.modelVariables}
    converted = {b.variable for b in (*pm.inputs, *pm.outputs) if not b.identity} if pm else set()
    for v in md.modelVariables:
        u = declared_unit(v)
        if (u in ("deg", "deg/s", "°") and v.causality in ("input", "output")
                and v.name not in converted):
            out.append(Finding("warn", "units", f"{v.name!r} is declared in {u} (the harness "
                               "works in rad)", f'map it with fmu_unit = "{u}", scale = '
                               f"{DEG!r} (pi/180; -pi/180 if it is also SAE-signed)"))
    if pm is not None:
        for b in (*pm.inputs, *pm.outputs):
            v = variables.get(b.variable)
            text = (getattr(v, "description", "") or "").lower() if v is not None else ""
            text = text.replace("counter-clockwise", "").replace("anticlockwise", "")
            if b.identity and any(k in text for k in ("sae", "clockwise", "to the right")):
                out.append(Finding("warn", "axes", f"{b.variable!r} ({b.name}): its description "
                                   f"says {v.description!r}: SAE J670 axes?",
                                   f"make sure [{'inputs' if b in pm.inputs else 'outputs'}] "
                                   f"{b.name} has scale = -1 (x -pi/180 for degrees)"))
    return out


def _dynamic(path: Path, pm: PortMap, md: Any) -> list[Finding]:
    from harness.fmi.isolated import open_unit

    ins = [b.name for b in pm.inputs]
    outs = [b.name for b in pm.outputs]
    need = [n for n in ("delta", "Fx") if n not in ins] + [
        n for n in ("x", "y", "psi", "vx", "r") if n not in outs]
    if need:
        return [Finding("skip", "dynamic checks", "the port map does not map "
                        f"{', '.join(need)}", "map the canonical vehicle signals")]
    plan = initial_plan(pm, md, path)
    params = plan.parameters(0.0, 0.0, 0.0, V_TEST) if not plan.preroll else {}
    if plan.legacy:
        params = {pm.parameters.get(k, k): v for k, v in params.items()}
    by_alias = {v.name: v for v in md.modelVariables}

    def known(alias: str) -> float | None:
        v = by_alias.get(pm.parameters.get(alias, alias))  # alias, else the same name
        try:
            return float(v.start) if v is not None and v.start is not None else None
        except ValueError:
            return None

    mass = known("m") or 1500.0
    unit = open_unit(path, "check", pm, params, H, isolate=True)
    i_d, i_f = ins.index("delta"), ins.index("Fx")
    ix = {n: outs.index(n) for n in ("x", "y", "psi", "vx", "r")}
    iv = outs.index("vy") if "vy" in outs else None
    u = [p.start for p in unit.inputs]
    pre = plan.preroll_time if plan.preroll else 2.0
    n_pre, n_turn = round(pre / H), round(6.0 / H)
    rows = []
    try:
        unit.initialize(0.0)
        for k in range(n_pre + n_turn):
            y = unit.get_outputs()
            if k >= n_pre + n_turn - round(2.0 / H):
                rows.append(y)
            u[i_d] = DELTA if k >= n_pre else 0.0
            u[i_f] = max(-4.0 * mass, min(4.0 * mass, mass * (V_TEST - y[ix["vx"]])))
            unit.set_inputs(u)
            unit.step(k * H, H)
    except Exception as e:  # a failing FMU is a finding
        return [Finding("fail", "dynamic checks", f"the FMU failed: {e}")]
    finally:
        unit.terminate()
    out = []
    r = sum(row[ix["r"]] for row in rows) / len(rows)
    dpsi = (rows[-1][ix["psi"]] - rows[0][ix["psi"]]) / (H * (len(rows) - 1))
    dy = (rows[-1][ix["y"]] - rows[0][ix["y"]]) / (H * (len(rows) - 1))
    psi_m = sum(row[ix["psi"]] for row in rows) / len(rows)
    vx = sum(row[ix["vx"]] for row in rows) / len(rows)
    vy = sum(row[iv] for row in rows) / len(rows) if iv is not None else 0.0
    dy_ref = vx * math.sin(psi_m) + vy * math.cos(psi_m)
    if r > 0:
        out.append(Finding("ok", "steering sign", f"positive steering turns left (ISO 8855): "
                           f"delta = +{DELTA} rad gives r = {r:.4g} rad/s"))
    else:
        out.append(Finding("fail", "steering sign", f"delta = +{DELTA} rad gives r = {r:.4g} "
                           "rad/s: the car turns right (SAE J670 steer or yaw sign?)",
                           "scale = -1 (x the unit factor) on [inputs] delta if the FMU steers "
                           "right-positive, or on [outputs] r and psi if its yaw is clockwise"))
    ratio = dpsi / r if r else math.nan
    if abs(ratio - 1) < 0.05:
        out.append(Finding("ok", "psi vs r", f"d psi/dt = {dpsi:.4g} matches r (ratio "
                           f"{ratio:.3f})"))
    elif abs(abs(ratio) - 1 / DEG) / (1 / DEG) < 0.05:
        out.append(Finding("fail", "psi vs r", f"d psi/dt / r = {ratio:.4g}: psi looks like "
                           "degrees", f"[outputs] psi: fmu_unit = \"deg\", scale = {DEG!r}"))
    else:
        out.append(Finding("fail", "psi vs r", f"d psi/dt / r = {ratio:.4g}, expected 1",
                           "scale = -1 on psi (or r) if one of them is clockwise-positive"))
    ry = dy / dy_ref if dy_ref else math.nan
    if abs(ry - 1) < 0.1:
        out.append(Finding("ok", "y vs heading", f"dy/dt = {dy:.4g} m/s follows the heading "
                           f"(ratio {ry:.3f})"))
    else:
        out.append(Finding("fail", "y vs heading", f"dy/dt = {dy:.4g} m/s but vx sin psi + vy "
                           f"cos psi = {dy_ref:.4g} (ratio {ry:.3g}): y "
                           f"{'mirrored (SAE J670: y to the right)' if ry < 0 else 'off'}",
                           "[outputs] y: scale = -1" if ry < 0 else "check y's unit/scale"))
    vals = {k: known(k) for k in ("m", "lf", "lr", "Cf", "Cr")}
    if all(v is not None for v in vals.values()):
        m, lf, lr, cf, cr = (vals[k] for k in ("m", "lf", "lr", "Cf", "Cr"))
        L = lf + lr
        K = m * (lr * cr - lf * cf) / (L * cf * cr)
        theory = vx / (L + K * vx * vx)
        g = (r / DELTA) / theory
        if abs(g - 1) < 0.25:
            out.append(Finding("ok", "yaw-rate gain", f"r/delta = {r / DELTA:.4g} 1/s, linear "
                               f"single track {theory:.4g} 1/s (ratio {g:.3f})"))
        elif abs(g - DEG) / DEG < 0.25:
            out.append(Finding("fail", "yaw-rate gain", f"r/delta is {g:.4g} x theory: delta "
                               "looks like degrees", f"[inputs] delta: fmu_unit = \"deg\", "
                               f"scale = {DEG!r}"))
        else:
            out.append(Finding("warn", "yaw-rate gain", f"r/delta = {r / DELTA:.4g} 1/s, "
                               f"theory {theory:.4g} 1/s (ratio {g:.3g})"))
    else:
        out.append(Finding("skip", "yaw-rate gain", "needs the FMU's m, lf, lr, Cf, Cr",
                           "alias them in [parameters] (m = \"...\", lf = ..., ...)"))
    out.append(Finding("warn", "mirror", "a map mirrored as a whole (every lateral sign flipped "
                       "consistently) moves like ISO: the units and descriptions above are the "
                       "only clue"))
    return out


def check_fmu(path: str | Path, portmap: str | Path | None = None) -> list[Finding]:
    """All findings for ``path`` (raises FmuArchiveError for an unusable archive)."""
    path = Path(path)
    info = check_archive(path)
    md = info.model_description
    f = [Finding("ok", "archive", f"{path.name}: FMI {md.fmiVersion}, model "
                 f"{md.modelName!r}, binary {info.binary}")]
    f += [Finding("warn", "modelDescription", w) for w in archive_warnings(info)]
    pm = load_portmap(portmap) if portmap is not None else identity_portmap(md)  # bad: exit 2
    try:
        pm = bind(pm, md, path)
    except PortMapError as e:
        f.append(Finding("fail", "port map", str(e)))
        return f + _unit_fixes(None, md)
    f.append(Finding("ok", "port map", f"{pm.where} fits ({len(pm.inputs)} inputs, "
                     f"{len(pm.outputs)} outputs)"))
    f += [Finding("warn", "port map", w) for w in (*dependency_warnings(md, pm, path),
                                                  *unit_warnings(md, pm, path))]
    try:
        plan = initial_plan(pm, md, path)
        how = ("parameters x0, y0, psi0, vx0" if plan.legacy else
               ("own pose + rigid transform" if plan.pose_own else "mapped pose") + ", " +
               (f"pre-roll {plan.preroll_time:g} s" if plan.preroll else "mapped speed"))
        f.append(Finding("ok", "initial state", how))
    except PortMapError as e:
        f.append(Finding("fail", "initial state", str(e)))
        return f + _unit_fixes(pm, md)
    return f + _unit_fixes(pm, md) + _dynamic(path, pm, md)


def write_html(findings: list[Finding], fmu: Path, out: Path) -> None:
    rows = "\n".join(
        f"<tr class='{x.level}'><td>{x.level.upper()}</td><td>{html.escape(x.topic)}</td>"
        f"<td>{html.escape(x.text)}</td><td>{html.escape(x.fix)}</td></tr>" for x in findings)
    out.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>check-fmu {fmu.name}</title>"
        "<style>td{padding:3px 8px;vertical-align:top}.fail{background:#fdd}.warn{background:"
        "#ffd}.ok{background:#dfd}</style></head><body>"
        f"<h1>check-fmu: {html.escape(str(fmu))}</h1><table><tr><th>verdict</th><th>check"
        f"</th><th>finding</th><th>fix</th></tr>\n{rows}</table></body></html>\n",
        encoding="utf-8")
