"""PX4 airframe files generated from the airframe YAML (SPEC §10, `px4:` section).

Files (paths relative to the output directory, which mirrors PX4's ROMFS/px4fmu_common):
- `init.d-posix/airframes/<sitl_autostart>_<sitl_model>`: posix SITL airframe for `octo-sitl
  plant` (simulator_mavlink), ID in 22000-22999;
- `init.d-posix/airframes/<sitl_autostart>_<sitl_model>.post`: runs after PX4's
  px4-rc.simulator (which sets EKF2_GPS_DELAY 10 for MAVLink simulators) to match our GPS delay;
- `init.d/airframes/<hardware_autostart>_<hardware_model>`: the same vehicle on a Pixhawk
  (8000-8999, octorotor X).

Consistency with the plant:
- CA_ROTORn_PX/PY/PZ: rotor n = paper m(n+1), FRD metres; CA_ROTORn_CT = c_T omega_max^2 (N, the
  thrust at full command); CA_ROTORn_KM = s_n c_Q / c_T (m, positive = CCW seen from above).
  PX4 builds per rotor thrust CT (0, 0, -1) and moment CT (r x axis) - CT KM axis (axis = (0, 0,
  -1)), which is C_A row by row up to a positive scale (1 / omega_max^2; tested).
- THR_MDL_FAC: PX4 models rotor thrust over full thrust as f u^2 + (1 - f) u; f is the least-
  squares fit of the actuator map's thrust curve (linear_speed: ~(omega_min + u delta)^2).
- MPC_THR_HOVER: the normalised collective thrust PX4 must command to hover, i.e. the value
  f u_h^2 + (1 - f) u_h of PX4's thrust model at the plant's hover control u_h.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.errors import ConfigError
from octo_sitl.physics.sensors import SensorConfig

MAV_TYPE_OCTOROTOR = 14
MOTOR_FUNCTION_1 = 101  # PWM_MAIN_FUNCn value of motor 1
THR_HOVER_RANGE = (0.1, 0.8)  # MPC_THR_HOVER limits in PX4
_MODEL_NAME = re.compile(r"^[A-Za-z0-9_]+$")


@dataclass(frozen=True)
class Px4Ids:
    """The `px4:` section: airframe IDs and file names."""

    sitl_autostart: int = 22800
    sitl_model: str = "none_octo_mini"
    hardware_autostart: int = 8800
    hardware_model: str = "octo_mini"
    title: str = "octo_mini"

    @classmethod
    def from_airframe(cls, airframe: Any) -> Px4Ids:
        """Parse and validate `airframe.document['px4']` (errors name file and key)."""
        where = str(getattr(airframe, "source", "?"))
        doc = (getattr(airframe, "document", {}) or {}).get("px4", {}) or {}
        if not isinstance(doc, dict):
            raise ConfigError(f"{where}: px4 must be a mapping, got {doc!r}")
        d = cls()

        def ident(key: str, default: int, lo: int, hi: int) -> int:
            v = doc.get(key, default)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ConfigError(f"{where}: px4.{key} must be an integer in [{lo}, {hi}], "
                                  f"got {v!r}")
            return v

        def name(key: str, default: str) -> str:
            v = doc.get(key, default)
            if not isinstance(v, str) or not _MODEL_NAME.match(v):
                raise ConfigError(f"{where}: px4.{key} must be letters, digits and _ only (PX4 "
                                  f"skips airframe files whose name has a dot), got {v!r}")
            return v

        title = doc.get("title", str(getattr(airframe, "name", d.title)))
        if not isinstance(title, str) or not title.strip() or "\n" in title:
            raise ConfigError(f"{where}: px4.title must be a one-line string, got {title!r}")
        return cls(ident("sitl_autostart", d.sitl_autostart, 22000, 22999),
                   name("sitl_model", d.sitl_model),
                   ident("hardware_autostart", d.hardware_autostart, 8000, 8999),
                   name("hardware_model", d.hardware_model), title.strip())

    @property
    def sitl_file(self) -> str:
        return f"init.d-posix/airframes/{self.sitl_autostart}_{self.sitl_model}"

    @property
    def sitl_post_file(self) -> str:
        return self.sitl_file + ".post"

    @property
    def hardware_file(self) -> str:
        return f"init.d/airframes/{self.hardware_autostart}_{self.hardware_model}"


@dataclass(frozen=True)
class RotorParams:
    """CA_ROTORn_* of one rotor (SI: m, N)."""

    px: float
    py: float
    pz: float
    km: float
    ct: float


def rotor_params(airframe: Any) -> list[RotorParams]:
    """PX4 rotor parameters of the airframe (rotor n = paper m(n+1))."""
    ct = airframe.thrust_coefficient * airframe.rotor_speed_max ** 2
    km = airframe.torque_coefficient / airframe.thrust_coefficient
    return [RotorParams(float(x), float(y), float(z), float(s) * km, ct)
            for (x, y, z), s in zip(airframe.rotor_position, airframe.rotor_spin, strict=True)]


def thrust_model_factor(amap: ActuatorMap, samples: int = 201) -> tuple[float, float]:
    """(THR_MDL_FAC f, largest |error|) of the least-squares fit of the map's relative thrust
    T(u)/T(1) by PX4's model f u^2 + (1 - f) u over u in [0, 1]."""
    u = np.linspace(0.0, 1.0, samples)
    t = amap.relative_thrust(u)
    basis = u * u - u  # t - u = f (u^2 - u)
    f = float(np.dot(basis, t - u) / np.dot(basis, basis))
    f = min(1.0, max(0.0, f))
    err = float(np.max(np.abs(f * u * u + (1 - f) * u - t)))
    return f, err


def hover_control(airframe: Any, amap: ActuatorMap) -> float:
    """The control u at which the eight rotors carry m g in the plant."""
    return amap.control(airframe.hover_rotor_speed)


def hover_thrust(airframe: Any, amap: ActuatorMap) -> float:
    """MPC_THR_HOVER: PX4's normalised thrust whose thrust-model command is the hover control."""
    f, _ = thrust_model_factor(amap)
    u = hover_control(airframe, amap)
    return f * u * u + (1.0 - f) * u


def _num(v: float) -> str:
    """A parameter value as PX4 prints them (6 significant digits, no exponent when short)."""
    if v == 0:
        return "0"
    s = f"{v:.6g}"
    return s


def geometry_params(airframe: Any) -> dict[str, float]:
    """The CA_* geometry and THR_MDL_FAC of the airframe, over PX4's defaults (as PX4 reads
    them from our file, before the derived gains)."""
    from octo_sitl.control.px4_multicopter import PX4_DEFAULTS
    rotors = rotor_params(airframe)
    f, _ = thrust_model_factor(ActuatorMap.from_airframe(airframe))
    out = dict(PX4_DEFAULTS, CA_ROTOR_COUNT=len(rotors), THR_MDL_FAC=float(_num(round(f, 4))))
    for n, r in enumerate(rotors):
        for key, v in zip(("PX", "PY", "PZ", "KM", "CT"), (r.px, r.py, r.pz, r.km, r.ct),
                          strict=True):
            out[f"CA_ROTOR{n}_{key}"] = float(_num(v))
    return out


def _param_lines(airframe: Any) -> list[str]:
    where = str(getattr(airframe, "source", "?"))
    amap = ActuatorMap.from_airframe(airframe)
    rotors = rotor_params(airframe)
    f, _ = thrust_model_factor(amap)
    hover = hover_thrust(airframe, amap)
    from octo_sitl.px4.tuning import derive_gains
    gains = derive_gains(airframe, geometry_params(airframe))
    if not THR_HOVER_RANGE[0] <= hover <= THR_HOVER_RANGE[1]:
        raise ConfigError(f"{where}: hover needs normalised thrust {hover:.3f}, outside PX4's "
                          f"MPC_THR_HOVER range {THR_HOVER_RANGE}: check the mass and motors")
    lines = [
        f"param set-default MAV_TYPE {MAV_TYPE_OCTOROTOR}",
        "",
        "param set-default CA_AIRFRAME 0",
        f"param set-default CA_ROTOR_COUNT {len(rotors)}",
    ]
    for n, r in enumerate(rotors):
        lines += [
            f"param set-default CA_ROTOR{n}_PX {_num(r.px)}",
            f"param set-default CA_ROTOR{n}_PY {_num(r.py)}",
            f"param set-default CA_ROTOR{n}_PZ {_num(r.pz)}",
            f"param set-default CA_ROTOR{n}_KM {_num(r.km)}",
            f"param set-default CA_ROTOR{n}_CT {_num(r.ct)}",
        ]
    lines.append("")
    for n in range(len(rotors)):
        lines.append(f"param set-default PWM_MAIN_FUNC{n + 1} {MOTOR_FUNCTION_1 + n}")
    lines += [
        "",
        f"param set-default THR_MDL_FAC {_num(round(f, 4))}",
        f"param set-default MPC_THR_HOVER {_num(round(hover, 4))}",
        "",
        "# Gains derived from the vehicle model (octo_sitl/px4/tuning.py, docs/px4_tuning.md)",
    ]
    lines += [f"param set-default {k} {_num(v)}" for k, v in gains.items()]
    return lines


def _header(airframe: Any, ids: Px4Ids, kind: str) -> list[str]:
    amap = ActuatorMap.from_airframe(airframe)
    f, err = thrust_model_factor(amap)
    u_h = hover_control(airframe, amap)
    ct = airframe.thrust_coefficient * airframe.rotor_speed_max ** 2
    src = Path(str(getattr(airframe, "source", "airframe.yaml"))).name
    return [
        "#!/bin/sh",
        "#",
        f"# @name {ids.title} ({kind})",
        "#",
        "# @type Octorotor x",
        "# @class Copter",
        "#",
        *(f"# @output MAIN{n} motor {n}" for n in range(1, 9)),
        "#",
        "# @maintainer octo-sitl",
        "#",
        f"# Generated by `octo-sitl airframe px4` from {src}: do not edit, regenerate.",
        "# Rotor n = paper m(n+1), FRD position in m; CT = c_T omega_max^2 "
        f"= {ct:.4g} N (thrust at full command);",
        "# KM = s c_Q / c_T (positive = CCW seen from above).",
        f"# Thrust curve: actuators.map {amap.kind}; PX4 model f u^2 + (1 - f) u fitted with "
        f"f = {f:.4f} (max error {err:.2%});",
        f"# hover: control u = {u_h:.4f} -> MPC_THR_HOVER = f u^2 + (1 - f) u.",
        "#",
        "",
        ". ${R}etc/init.d/rc.mc_defaults",
        "",
    ]


def sitl_airframe(airframe: Any) -> str:
    """Text of the posix SITL airframe file."""
    ids = Px4Ids.from_airframe(airframe)
    lines = _header(airframe, ids, "SITL, octo-sitl plant")
    return "\n".join(lines + _param_lines(airframe)) + "\n"


def ekf2_sitl_params(airframe: Any) -> dict[str, float]:
    """EKF2 settings matched to the plant's sensor models (`sensors:`; SITL only):
    - EKF2_GPS_DELAY: the plant delays fixes by sensors.gps.delay_s;
    - EKF2_HGT_REF 0 (barometer): our barometer has no drift (bias_Pa 0) while the GPS height
      carries a slow Gauss-Markov error (position_error_vertical_sigma_m, 0.3 m over 100 s),
      which PX4's default GPS height reference would pass to the altitude;
    - EKF2_BARO_NOISE: the barometer's noise in m (noise_Pa / (rho g) at PX4's default home, ISA),
      instead of PX4's 3.5 m default for real (drifting) sensors;
    - EKF2_GND_EFF_DZ 0: the plant's barometer sees no ground effect (PX4's 4 m dead zone
      on the barometer while the land detector flags ground effect, measured for 12 s after
      take-off, let the GPS height error through);
    - EKF2_GPS_CTRL 5 (horizontal position and 3D velocity, no GPS height): the GPS height's
      slow error adds nothing to the driftless barometer.
    """
    from octo_sitl.physics.environment import PX4_HOME, isa_density
    cfg = SensorConfig.from_airframe(airframe)
    rho = isa_density(PX4_HOME.altitude_m)
    baro_m = max(0.01, cfg.baro_noise / (rho * float(airframe.gravity)))
    return {"EKF2_GPS_DELAY": cfg.gps_delay * 1000.0, "EKF2_HGT_REF": 0,
            "EKF2_BARO_NOISE": round(baro_m, 3), "EKF2_GND_EFF_DZ": 0.0, "EKF2_GPS_CTRL": 5}


POSITIONING_MODES = ("gps", "mocap", "flow")  # `airframe px4 --positioning`


def positioning_for_world(world: Any) -> str:
    """The EKF2 positioning of a world: gps where it has GPS (and without a world), else mocap
    where it has motion capture, else flow (optical flow + range)."""
    if world is None or world.has_gps:
        return "gps"
    if "mocap" in world.positioning:
        return "mocap"
    return "flow"


def ekf2_mocap_params(airframe: Any, mocap: Any = None, step_s: float = 0.004
                      ) -> dict[str, float]:
    """EKF2 on motion capture (ODOMETRY as external vision; docs/positioning.md), matched to
    the plant's mocap model `mocap` (physics.mocap.MocapConfig; default: its defaults):
    - EKF2_GPS_CTRL 0, SYS_HAS_GPS 0: no GPS in the room (the plant sends no HIL_GPS), and
      commander's checks do not ask for one;
    - EKF2_EV_CTRL 11: horizontal and vertical position and yaw from the tracker; not its
      velocity (a tracker differentiates it; fused at the 0.01 m/s floor of EKF2_EVV_NOISE,
      PX4 v1.15.4 refused to arm at rest: "Preflight Fail: velocity estimate error",
      commander's COM_ARM_EKF_VEL 0.5 check of EKF2's velocity test ratio);
    - EKF2_HGT_REF 3 (vision): the tracker is the height reference; the barometer is still fused;
    - EKF2_MAG_TYPE 5 (none): the heading is the tracker's yaw (a magnetometer indoors is
      disturbed; the plant's is not, but the room's frame is the tracker's);
    - EKF2_EV_DELAY: the delivered latency (rounded up to the 4 ms step, as PX4 stamps it);
    - EKF2_EV_NOISE_MD 0 with EKF2_EVP/EVA_NOISE the model's sigmas raised to PX4's
      parameter minimums (0.01 m, 0.05 rad): the ODOMETRY's own variances are used, these
      are their lower bounds (EKF2 v1.15 also floors position at 1 cm).
    """
    from octo_sitl.physics.mocap import MocapConfig
    m = mocap or MocapConfig()
    return {"EKF2_GPS_CTRL": 0, "SYS_HAS_GPS": 0, "EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3,
            "EKF2_MAG_TYPE": 5,
            "EKF2_EV_DELAY": round(m.delivered_latency(step_s) * 1000.0, 3),
            "EKF2_EV_NOISE_MD": 0,
            "EKF2_EVP_NOISE": round(max(0.01, m.position_noise_m), 4),
            "EKF2_EVA_NOISE": round(max(0.05, math.radians(m.attitude_noise_deg)), 4)}


# the EKF2_* / SYS_* settings of `ekf2_mocap_params` our autopilot honours (the rest are
# PX4's noise settings, which its complementary filter has no use for)
OURS_HONOURED = ("EKF2_GPS_CTRL", "SYS_HAS_GPS", "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_MAG_TYPE",
                 "EKF2_EV_DELAY")


def ours_mocap_params(airframe: Any, mocap: Any = None, step_s: float = 0.004
                      ) -> dict[str, float]:
    """Our autopilot's parameters on motion capture: PX4's (`ekf2_mocap_params`) that it
    honours (docs/positioning.md)."""
    values = ekf2_mocap_params(airframe, mocap, step_s)
    return {k: values[k] for k in OURS_HONOURED}


def ekf2_flow_params(airframe: Any) -> dict[str, float]:
    """EKF2 on optical flow + a downward range finder (no GPS, no vision): EKF2_OF_CTRL 1,
    EKF2_RNG_CTRL 1 (conditional), EKF2_HGT_REF 0 (barometer; the range finder helps near the
    floor), EKF2_EV_CTRL 0, EKF2_GPS_CTRL 0, SYS_HAS_GPS 0; the plant sends HIL_OPTICAL_FLOW
    and DISTANCE_SENSOR there (docs/positioning.md)."""
    return {"EKF2_GPS_CTRL": 0, "SYS_HAS_GPS": 0, "EKF2_EV_CTRL": 0, "EKF2_OF_CTRL": 1,
            "EKF2_RNG_CTRL": 1, "EKF2_HGT_REF": 0}


def ours_flow_params(airframe: Any) -> dict[str, float]:
    """Our autopilot's parameters on optical flow + range: PX4's (`ekf2_flow_params`), all of
    which it honours (autopilot/flow_fusion.py; docs/positioning.md)."""
    return dict(ekf2_flow_params(airframe))


def sitl_post(airframe: Any, positioning: str = "gps", mocap: Any = None) -> str:
    """Text of the SITL .post file (EKF2 settings of `ekf2_sitl_params`, and for `mocap` or
    `flow` positioning those of `ekf2_mocap_params` / `ekf2_flow_params` over them)."""
    if positioning not in POSITIONING_MODES:
        raise ConfigError(f"--positioning must be one of {', '.join(POSITIONING_MODES)}, got "
                          f"{positioning!r}")
    if positioning != "gps":
        return _sitl_post_indoor(airframe, positioning, mocap)
    cfg = SensorConfig.from_airframe(airframe)
    p = ekf2_sitl_params(airframe)
    return "\n".join([
        "#!/bin/sh",
        "#",
        "# Generated by `octo-sitl airframe px4`: runs after px4-rc.simulator, which sets",
        "# EKF2_GPS_DELAY 10 for MAVLink simulators. EKF2 matched to the plant's sensors:",
        f"# GPS fixes delayed by sensors.gps.delay_s = {cfg.gps_delay:g} s; height from the",
        "# barometer (no drift in the plant; the GPS height has a slow error); barometer noise",
        f"# {cfg.baro_noise:g} Pa = {p['EKF2_BARO_NOISE']:g} m at home, and no ground effect;",
        "# GPS height not fused (its slow error adds nothing to the barometer).",
        "#",
        "",
        *(f"param set-default {k} {_num(v)}" for k, v in p.items()),
    ]) + "\n"


def _sitl_post_indoor(airframe: Any, positioning: str, mocap: Any) -> str:
    cfg = SensorConfig.from_airframe(airframe)
    p = {k: v for k, v in ekf2_sitl_params(airframe).items()
         if k not in ("EKF2_GPS_DELAY", "EKF2_GPS_CTRL", "EKF2_HGT_REF")}
    if positioning == "mocap":
        from octo_sitl.physics.mocap import MocapConfig
        m = mocap or MocapConfig()
        p.update(ekf2_mocap_params(airframe, m))
        what = [f"# Motion capture: ODOMETRY at {m.rate_hz:g} Hz, noise "
                f"{m.position_noise_m * 1e3:g} mm, {m.attitude_noise_deg:g} deg, "
                f"{m.velocity_noise_m_s:g} m/s, delivered",
                f"# {p['EKF2_EV_DELAY']:g} ms late; fused as external vision (position and "
                "yaw; height reference); no GPS, no magnetometer heading."]
    else:
        p.update(ekf2_flow_params(airframe))
        what = ["# Optical flow (not sent by the plant yet) + range finders; no GPS, no vision."]
    return "\n".join([
        "#!/bin/sh",
        "#",
        f"# Generated by `octo-sitl airframe px4 --positioning {positioning}`: runs after",
        "# px4-rc.simulator. EKF2 matched to the plant's sensors indoors:",
        *what,
        f"# Barometer noise {cfg.baro_noise:g} Pa = {p['EKF2_BARO_NOISE']:g} m at home, "
        "no ground effect.",
        "#",
        "",
        *(f"param set-default {k} {_num(v)}" for k, v in p.items()),
    ]) + "\n"


def hardware_airframe(airframe: Any) -> str:
    """Text of the Pixhawk airframe file."""
    ids = Px4Ids.from_airframe(airframe)
    lines = _header(airframe, ids, "Pixhawk")
    lines.insert(-3, "# THR_MDL_FAC and MPC_THR_HOVER come from the simulation model: measure "
                     "them on the real")
    lines.insert(-3, "# vehicle (thrust stand, hover throttle) and calibrate the ESCs before "
                     "flying.")
    lines.insert(-3, "#")
    return "\n".join(lines + _param_lines(airframe)) + "\n"


def airframe_files(airframe: Any, positioning: str = "gps", mocap: Any = None
                   ) -> dict[str, str]:
    """All generated files: relative path -> text (the SITL .post for `positioning`)."""
    ids = Px4Ids.from_airframe(airframe)
    return {
        ids.sitl_file: sitl_airframe(airframe),
        ids.sitl_post_file: sitl_post(airframe, positioning, mocap),
        ids.hardware_file: hardware_airframe(airframe),
    }


def write_files(files: dict[str, str], out_dir: Path) -> list[Path]:
    """Write `files` under `out_dir` (shell scripts: mode 0755); returns the paths."""
    written = []
    for rel, text in files.items():
        path = out_dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        path.chmod(0o755)
        written.append(path)
    return written


def stale_files(files: dict[str, str], out_dir: Path) -> list[str]:
    """Relative paths whose file under `out_dir` is missing or differs from `files`."""
    stale = []
    for rel, text in files.items():
        path = out_dir / rel
        if not path.is_file() or path.read_text() != text:
            stale.append(rel)
    return stale


_PARAM = re.compile(r"^\s*param\s+set-default\s+([A-Z0-9_]+)\s+(\S+)\s*$")


def parse_params(text: str) -> dict[str, float]:
    """`param set-default NAME VALUE` lines of an airframe file -> {NAME: value}."""
    out = {}
    for line in text.splitlines():
        m = _PARAM.match(line)
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def px4_params(airframe: Any) -> dict[str, float]:
    """PX4 defaults overlaid with the parameters of our generated SITL airframe file (what
    real PX4 flies with `octo-sitl px4`)."""
    from octo_sitl.control.px4_multicopter import PX4_DEFAULTS
    return {**PX4_DEFAULTS, **parse_params(sitl_airframe(airframe))}


def px4_effectiveness(params: dict[str, float]) -> np.ndarray:
    """PX4's multicopter effectiveness (6 x n: moments x, y, z; forces x, y, z) from CA_
    parameters (SPEC §10): thrust CT axis, moment CT (r x axis) - CT KM axis, axis (0, 0, -1)."""
    from octo_sitl.control.px4_multicopter import effectiveness_matrix
    return effectiveness_matrix(params)


def default_out_dir(airframe: Any) -> Path:
    """`px4/` next to the airframe YAML (the repository's airframe/px4)."""
    src = getattr(airframe, "source", None)
    return (Path(src).parent if src else Path("airframe")) / "px4"
