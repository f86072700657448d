"""``scmil check-fmu`` against deliberately mis-mapped cars (tests/foreign_fmus/mismaps.py).

The family: the SAE J670 / degrees car's right port map with one port (delta, x, y, psi, vx,
vy, r, ay, Fyf) wrong in one way (sign, x/÷ pi/180, x/÷ 1000, a wrong FMU unit), and the
unit-less car with its steer or speed bound in the wrong unit. For every one the check fails,
names one fix for that port alone, the fix is the right map entry, and the map with the fix
applied passes check-fmu. Then the cases of issue 19 through the real CLI, and ``--html``
places that cannot be written (refused before any work).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from bad_inputs.common import Scmil
from foreign_fmus.make import PORTMAPS
from foreign_fmus.mismaps import KINDS, PORTS, Mismap, family, patched, read, same_ports

from harness.fmi.check import DEG, Finding, _static, axes_sense, check_fmu
from harness.fmi.portmap import Binding, PortMap

SAE = [(s, p, k) for s, p in PORTS for k in KINDS]
#: the car without declared units: the issue's steer input bound in degrees, km/h for m/s
BARE = [("inputs", "delta", "unit"), ("outputs", "vx", "unit")]
NEG_DEG = "-0.017453292519943295"
PSI = f'psi = {{ variable = "heading", unit = "rad", fmu_unit = "deg", scale = {NEG_DEG} }}'
PSI_DEG = 'psi = { variable = "heading", unit = "rad", fmu_unit = "deg", scale = -1.0 }'


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Mismap]:
    out = tmp_path_factory.mktemp("mismaps")
    found = family(out / "sae", "SaeCar")
    for section, port, kind in BARE:
        found += family(out / "bare", "BareCar", ports=((section, port),), kinds=(kind,))
    return {c.name: c for c in found}


_RECHECKED: dict[tuple, list[Finding]] = {}


def _recheck(fmu: Path, path: Path, car: str) -> list[Finding]:
    """check-fmu of a patched map; maps that bind every port alike are checked once (the
    check is deterministic and reads nothing else of the file)."""
    key = (car, *sorted((s, k, repr(sorted(e.items())) if isinstance(e, dict) else repr(e))
                        for s in ("inputs", "outputs", "initial")
                        for k, e in read(path).get(s, {}).items()))
    if key not in _RECHECKED:
        _RECHECKED[key] = check_fmu(fmu, path)
    return _RECHECKED[key]


def _ids(rows: list[tuple[str, str, str]], car: str) -> list[str]:
    return [f"{car}-{p}-{k}" for _, p, k in rows]


@pytest.mark.parametrize(("car", "section", "port", "kind"),
                         [("SaeCar", *r) for r in SAE] + [("BareCar", *r) for r in BARE],
                         ids=_ids(SAE, "SaeCar") + _ids(BARE, "BareCar"))
def test_every_mismapped_port_gets_its_right_fix(
        cases: dict[str, Mismap], foreign_fmus: dict[str, Path], tmp_path: Path, car: str,
        section: str, port: str, kind: str) -> None:
    case = cases[f"{car}-{port}-{kind}"]
    fmu = foreign_fmus[car]
    findings = check_fmu(fmu, case.path)
    fails = [f for f in findings if f.level == "fail"]
    assert fails, f"{case.name}: the mis-mapped port passed every check"
    # one change is named, for the mis-mapped port only, and it is the right entry
    (named,) = {f.fix for f in fails}
    assert named.startswith(f"[{section}] {port}: ") and named.count("[") == 1, named
    (fix,) = [f for f in fails if f.topic in ("diagnosis", "port map")]
    assert fix.patch and all(p[:2] == (section, port) for p in fix.patch), fix
    assert f"scale = {fix.patch[0][2]['scale']!r}" in named
    applied = patched(case.path, fix.patch, tmp_path / "fixed.toml")
    assert same_ports(applied, PORTMAPS[car]), (named, read(applied)[section][port],
                                                case.right)
    # every other suggestion (units, axes warnings) is right as well
    for f in findings:
        for sec, name, change in f.patch:
            entry = {**read(case.path)[sec][name], **change}
            assert sec == section and name == port, f
            assert entry["scale"] == pytest.approx(case.right.get("scale", 1.0), rel=1e-12), f
    # and with the fix applied check-fmu passes
    again = _recheck(fmu, applied, car)
    assert not [f for f in again if f.level == "fail"], [f.text for f in again]


def test_two_ports_off_is_no_single_fix(foreign_fmus: dict[str, Path], tmp_path: Path) -> None:
    """Heading left in degrees and y left in SAE axes: no single change explains it, and the
    check says so instead of naming one."""
    bad = tmp_path / "two.toml"
    bad.write_text(PORTMAPS["SaeCar"].read_text().replace(PSI, PSI_DEG).replace(
        'y = { variable = "pos_y", unit = "m", scale = -1.0 }',
        'y = { variable = "pos_y", unit = "m" }'))
    findings = check_fmu(foreign_fmus["SaeCar"], bad)
    (d,) = [f for f in findings if f.topic == "diagnosis"]
    assert d.level == "fail" and "none makes every check pass" in d.text and not d.patch
    assert all(f.fix.startswith("no single port-map change") for f in findings
               if f.level == "fail")


# ---- the cases of issue 19, through the real CLI ------------------------------------------

def _scmil(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                          os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "harness.commands.cli", *args],
                          capture_output=True, text=True, env=env, timeout=600, cwd=cwd)


def _fix_lines(stdout: str) -> list[str]:
    return [ln.strip()[5:] for ln in stdout.splitlines() if ln.strip().startswith("fix: ")]


def test_steer_bound_as_radians_is_a_gain_fail_naming_delta(
        cases: dict[str, Mismap], foreign_fmus: dict[str, Path], tmp_path: Path) -> None:
    """The steer input of the degree car bound as radians: the yaw-rate gain is 1/57.3 of
    theory, a FAIL (was a WARN); the fix names [inputs] delta and its scale, nothing else;
    with it applied check-fmu passes."""
    case = cases["SaeCar-delta-/deg"]
    html = tmp_path / "r.html"
    p = _scmil("check-fmu", str(foreign_fmus["SaeCar"]), "--portmap", str(case.path),
               "--html", str(html))
    assert p.returncode == 1, p.stdout + p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    gain = next(ln for ln in p.stdout.splitlines() if "yaw-rate gain" in ln)
    assert gain.startswith("FAIL") and "ratio 0.0175" in gain, gain
    fixes = _fix_lines(p.stdout)
    assert f"[inputs] delta: scale = {NEG_DEG} (was -1.0; x pi/180)" in fixes, fixes
    assert not [f for f in fixes if f.startswith("[outputs]")], fixes
    text = case.path.read_text().replace("scale = -1.0\n", f"scale = {NEG_DEG}\n", 1)
    (tmp_path / "fixed.toml").write_text(text)
    assert same_ports(tmp_path / "fixed.toml", PORTMAPS["SaeCar"])
    p = _scmil("check-fmu", str(foreign_fmus["SaeCar"]), "--portmap",
               str(tmp_path / "fixed.toml"), "--html", str(html))
    assert p.returncode == 0, p.stdout + p.stderr


def test_steer_in_degrees_on_a_radian_car(cases: dict[str, Mismap],
                                         foreign_fmus: dict[str, Path]) -> None:
    """The issue's own case: a radian steer input converted as degrees (the FMU steers 57 x
    too much): the gain ratio about 54 is a FAIL, and the fix is delta's scale, not y."""
    findings = check_fmu(foreign_fmus["BareCar"], cases["BareCar-delta-unit"].path)
    gain = next(f for f in findings if f.topic == "yaw-rate gain")
    assert gain.level == "fail" and 40 < gain.value < 60, gain
    assert gain.fix.startswith('[inputs] delta: fmu_unit = "rad", scale = 1.0'), gain.fix
    assert not [f for f in findings if f.fix.startswith("[outputs] y") or " y off" in f.text]


def test_sae_car_mapped_without_sign_flips_is_flagged_on_every_port(
        foreign_fmus: dict[str, Path], tmp_path: Path) -> None:
    """Degrees converted, no sign flipped: moves like ISO (a mirror), but the heading
    ('clockwise positive') and the steer input ('positive to the RIGHT') are flagged by their
    descriptions, with the fix -pi/180."""
    text = (PORTMAPS["SaeCar"].read_text().replace(f"scale = {NEG_DEG}",
                                                   "scale = 0.017453292519943295")
            .replace(", scale = -1.0", ""))
    naive = tmp_path / "naive.toml"
    naive.write_text(text)
    p = _scmil("check-fmu", str(foreign_fmus["SaeCar"]), "--portmap", str(naive), "--html",
               str(tmp_path / "r.html"))
    assert "Traceback" not in p.stdout + p.stderr
    warned = {ln.split("(")[0].split(":", 1)[1].strip() for ln in p.stdout.splitlines()
              if ln.startswith("WARN  axes")}
    assert {"[inputs] delta", "[outputs] psi", "[outputs] r", "[initial] y",
            "[initial] psi"} <= warned, p.stdout
    fixes = _fix_lines(p.stdout)
    for port in ("[inputs] delta", "[outputs] psi", "[outputs] r", "[initial] psi"):
        assert f"{port}: scale = {NEG_DEG}" in fixes, (port, fixes)
    assert "[initial] y: scale = -1.0" in fixes


def test_sae_heading_with_scale_minus_one(foreign_fmus: dict[str, Path],
                                          tmp_path: Path) -> None:
    """An SAE heading flipped but left in degrees: the fix is -pi/180 (was +pi/180), on psi
    alone: no 'y off', no scale = -1 on y."""
    bad = tmp_path / "psi.toml"
    bad.write_text(PORTMAPS["SaeCar"].read_text().replace(PSI, PSI_DEG))
    p = _scmil("check-fmu", str(foreign_fmus["SaeCar"]), "--portmap", str(bad), "--html",
               str(tmp_path / "r.html"))
    assert p.returncode == 1, p.stdout + p.stderr
    fixes = _fix_lines(p.stdout)
    assert f"[outputs] psi: scale = {NEG_DEG} (was -1.0; x pi/180)" in fixes, fixes
    assert all(f.startswith("[outputs] psi:") for f in fixes), fixes
    assert " y off" not in p.stdout and "[outputs] y" not in p.stdout


# ---- --html that cannot be written: refused before any work --------------------------------

def _below_file(tmp: Path) -> Path:
    (tmp / "file").write_text("x")
    return tmp / "file" / "r.html"


HTML = [
    ("folder", lambda tmp: tmp, ("is a folder",)),
    ("below-a-file", _below_file, ("is a file, not a folder",)),
    ("not-writable", lambda tmp: Path("/proc/self/r.html"), ("not writable",)),
    ("parent-not-creatable", lambda tmp: Path("/proc/self/sub/r.html"),
     ("cannot create the folder",)),
]


@pytest.mark.parametrize(("make", "says"), [c[1:] for c in HTML], ids=[c[0] for c in HTML])
def test_html_place_refused_before_any_work(capsys: pytest.CaptureFixture[str],
                                            foreign_fmus: dict[str, Path], tmp_path: Path,
                                            make, says: tuple[str, ...]) -> None:
    html = make(tmp_path)
    err = Scmil(capsys).error("check-fmu", foreign_fmus["SaeCar"], "--portmap",
                              PORTMAPS["SaeCar"], "--html", html, names=(f"--html {html}",
                                                                         *says))
    assert err.startswith(f"scmil: error: --html {html}: "), err
    assert capsys.readouterr().out == ""  # no finding printed: nothing was checked


def test_default_html_in_an_unwritable_folder(foreign_fmus: dict[str, Path]) -> None:
    """Without --html the report goes to the current folder: one that cannot be written is
    refused up front too (real CLI, run from /proc/self)."""
    p = _scmil("check-fmu", str(foreign_fmus["SaeCar"]), "--portmap", str(PORTMAPS["SaeCar"]),
               cwd=Path("/proc/self"))
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.startswith("scmil: error: --html check-fmu-SaeCar.html: "), p.stderr
    assert p.stdout == ""


# ---- reading descriptions -------------------------------------------------------------------

@pytest.mark.parametrize(("text", "sense"), [
    ("heading, clockwise positive (SAE J670)", "sae"),
    ("front wheel steer angle, positive to the RIGHT (SAE J670)", "sae"),
    ("steer angle, positive = right turn", "sae"),
    ("yaw angle, counter-clockwise positive, not wrapped", "iso"),
    ("lateral position, positive to the left (ISO 8855)", "iso"),
    ("front wheel steer angle", None),
    ("position in a right-handed frame, z up", None),
])
def test_axes_sense(text: str, sense: str | None) -> None:
    assert axes_sense(text) == sense


def test_a_unitless_steer_whose_description_says_degrees_and_right() -> None:
    """An FMU that declares no unit but describes its steer input as degrees, positive to the
    right: mapped as plain radians, it is flagged with the entry that converts and flips."""
    md = SimpleNamespace(modelVariables=[SimpleNamespace(
        name="steer", causality="input", unit=None, declaredType=None,
        description="steering wheel angle in degrees, positive = right turn")])
    pm = PortMap((Binding("delta", "steer", "rad", "rad"),), ())
    (f,) = [f for f in _static(pm, md) if f.level == "warn"]
    assert f.topic == "axes" and "right turn" in f.text and "degrees?" in f.text, f.text
    assert f.patch == (("inputs", "delta", {"fmu_unit": "deg", "scale": -DEG}),)
    assert f.fix == f'[inputs] delta: fmu_unit = "deg", scale = {NEG_DEG}'
