"""The built-in benthic hydrothermal site: a seabed grid and the 215-point survey route planned over it.

Seed paper Section 4.1 and Fig. 6: "the AUV is expected to descend along the gentle slope and then travel at
a fixed height of 2 m near the bottom throughout the dense deposit area and finally circle the active
hydrothermal vent"; Section 6 (pool test): released at 4.3 m depth heading -58 deg, a rising spiral around
the vent turning the heading by more than 260 deg, ending at 3.5 m depth heading 150 deg at 0.38 m/s.

Design (pool scale, NED metres, z = depth positive down)
--------------------------------------------------------
The horizontal path is designed by its heading profile psi(s) against arc length s and integrated, so the
yaw of every way-point IS the path tangent (course):

1. slope, s in [0, 30] m: heading -58 deg down a gentle slope (seabed 6.45 m -> 8.5 m deep over 30 m, 4 deg
   on average), then a gentle left bend to -78 deg;
2. dense deposit field, s in about [34, 80] m: two +-18 deg meanders over bumpy terrain (seeded deposit mounds
   0.3-0.8 m high) at 2 m altitude;
3. a left turn to -120 deg, then a clockwise (heading increasing) rising spiral around the active vent whose
   radius shrinks from 5.0 m to 3.5 m while the heading turns 270 deg to 150 deg and the depth rises to 3.5 m.

The active vent chimney stands at ``VENT_XY`` (north, east) = (27.7, -87.0) m: a 2.0 m chimney on a 0.8 m
mound, base depth 8.5 m; the spiral's mean centre of curvature is placed exactly there, which puts the
release point (the first row) within 0.1 m of the local origin (0, 0), 4.3 m deep.
Speeds (3-D, along the path) are 0.30-0.45 m/s: 0.30 at release, 0.45 down the slope, 0.35 over the field,
0.32 -> 0.38 in the spiral. The path is 111 m long and takes 307 s (614 beats of 0.5 s): longer than the
pool test's 350 beats, because 215 points at 0.3-0.5 m/s over a real field need that. Way-points are placed more densely in curves (horizontal curvature and depth
curvature), with seeded jitter, so their timing is irregular as a planner's would be.
The route compresses like the paper's: plain greedy knot removal under eq. (33) (a_k = 5e-4) reaches
Phi = 0.079 at K = 132 (paper Table 2, iSMA: K = 114, Phi = 0.0818; all 215 points: Phi = 0.1075).

Everything is deterministic for a seed (numpy ``default_rng``). The shipped files in ``protocols/data/``
are these functions' output; ``python -m companion.builtin --write protocols/data`` regenerates them and a
test checks they have not drifted. `builtin_seabed()` reads the shipped seabed with ``importlib.resources``
(read-only package data, no other I/O), so the SITL can use the same terrain without importing companion.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import brentq

from protocols.errors import InputError
from protocols.route import Route, freeze_float_arrays, route_from_arrays

# ---- site design parameters ----------------------------------------------------------------------------
SITE_SEED = 215                     # default seed of the shipped site
N_ROUTE_POINTS = 215                # paper Section 4.1: "established empirically with 215 nodes"
VENT_XY = (27.7, -87.0)              # active vent chimney (north, east) m
START_HEADING_DEG = -58.0           # paper Section 6.1 initial heading
SPIRAL_ENTRY_HEADING_DEG = -120.0
SPIRAL_TURN_DEG = 270.0             # > 260 deg (paper Section 7); ends at -120 + 270 = 150 deg
SPIRAL_RADIUS_M = (5.0, 3.5)        # start, end
SPIRAL_CURVATURE_RAMP_M = 3.0       # curvature grows from 0 over this arc length (no kink)
APPROACH_LENGTH_M = 90.0            # slope + field + turn, before the spiral
SLOPE_LENGTH_M = 30.0
FIELD_S_M = (34.0, 80.0)            # arc-length span of the dense deposit field
MEANDER_AMPLITUDE_DEG = 18.0
MEANDER_WAVELENGTH_M = 22.0
SHELF_DEPTH_M = 6.45                # seabed at the release point -> released at 4.3 m with 2 m altitude
FIELD_DEPTH_M = 8.5                 # seabed beyond the slope
SURVEY_ALTITUDE_M = 2.0             # paper: "a fixed height of 2 m near the bottom"
MIN_PLANNED_ALTITUDE_M = 1.5        # terrain following never plans lower than this
ALTITUDE_SMOOTHING_M = 0.6          # along-track smoothing of the terrain-following depth
END_DEPTH_M = 3.5                   # paper Section 6.3
N_MOUNDS = 36
MOUND_HEIGHT_M = (0.3, 0.8)
MOUND_SIGMA_M = (1.2, 2.2)
MOUND_LATERAL_SD_M = 2.5
MOUND_VENT_CLEARANCE_M = 7.0
VENT_CHIMNEY = (2.0, 0.7)           # height, sigma m
VENT_MOUND = (0.8, 3.5)
ROUGHNESS_M = 0.05                  # seeded small-scale seabed roughness amplitude
ROUGHNESS_WAVELENGTH_M = (3.0, 12.0)
N_ROUGHNESS_MODES = 12
SPEED_PROFILE_MPS = (0.30, 0.45, 0.35, 0.32, 0.38)   # release, slope, field, spiral start, end
WAYPOINT_CURVATURE_GAIN = 1.5       # point density 1 + gain * |kappa| / (1/5 m)
WAYPOINT_DEPTH_CURVATURE_GAIN = 1.0
WAYPOINT_JITTER = 0.3               # fraction of the local spacing
GRID_STEP_M = 0.5
GRID_MARGIN_M = 12.0
PLAN_STEP_M = 0.01                  # arc-length step of the fine design path
# decimals shipped: route 0.1 ms, 0.01 mm, 1e-4 deg -- far below eq. (33)'s a_k, so rounding noise does not
# decide which points are worth keeping (at 0.01 s / 1 mm the route would barely compress); seabed 1 mm
ROUND_T, ROUND_XYZ, ROUND_YAW, ROUND_SEABED = 4, 5, 4, 3

_DATA_PACKAGE = "protocols.data"
ROUTE_FILE = "hydrothermal_route.csv"
MISSION_FILE = "hydrothermal_mission.toml"   # hand-written example mission flying the built-in route
SEABED_FILE = "hydrothermal_seabed.npz"


# ---- the seabed -----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Seabed:
    """Seabed depth (m, positive down) on a regular grid: ``depth[i, j]`` at north ``x[i]``, east ``y[j]``."""

    x: np.ndarray
    y: np.ndarray
    depth: np.ndarray
    source: str = field(default="<memory>")

    def __post_init__(self) -> None:
        freeze_float_arrays(self, ("x", "y", "depth"))
        _check_grid(self.x, self.y, self.depth, self.source)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) m."""
        return float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1])

    def contains(self, x, y) -> np.ndarray:
        x0, x1, y0, y1 = self.bounds
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def depth_at(self, x, y) -> np.ndarray:
        """Bilinear seabed depth at (x, y), any broadcastable shapes; outside the grid the edge is extended."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        i, fx = _cell(self.x, x)
        j, fy = _cell(self.y, y)
        d = self.depth
        return ((1 - fx) * ((1 - fy) * d[i, j] + fy * d[i, j + 1])
                + fx * ((1 - fy) * d[i + 1, j] + fy * d[i + 1, j + 1]))

    def altitude(self, x, y, z) -> np.ndarray:
        """Height above the seabed of a point at depth z."""
        return self.depth_at(x, y) - np.asarray(z, dtype=float)

    def to_npz_bytes(self) -> bytes:
        """A byte-reproducible ``.npz`` (fixed zip timestamps) with arrays ``x``, ``y``, ``depth``."""
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in ("x", "y", "depth"):
                member = io.BytesIO()
                np.lib.format.write_array(member, np.ascontiguousarray(getattr(self, name)), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, member.getvalue())
        return buf.getvalue()

    @classmethod
    def from_npz_bytes(cls, data: bytes, source: str = "<memory>") -> "Seabed":
        """Parse an ``.npz`` with arrays ``x``, ``y``, ``depth`` (validated; no pickles)."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                missing = [k for k in ("x", "y", "depth") if k not in npz.files]
                if missing:
                    raise InputError(source, None, missing[0], "missing array in seabed npz")
                arrays = {k: npz[k] for k in ("x", "y", "depth")}
        except InputError:
            raise
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
            raise InputError(source, None, None, f"not a readable seabed npz ({type(e).__name__})") from None
        return cls(source=source, **arrays)


def _check_grid(x: np.ndarray, y: np.ndarray, depth: np.ndarray, source: str) -> None:
    for name, axis in (("x", x), ("y", y)):
        if axis.ndim != 1 or axis.shape[0] < 2:
            raise InputError(source, None, name, "grid axis must be 1-D with at least 2 values")
        if not np.all(np.isfinite(axis)) or np.any(np.diff(axis) <= 0):
            raise InputError(source, None, name, "grid axis must be finite and strictly increasing")
    if depth.shape != (x.shape[0], y.shape[0]):
        raise InputError(source, None, "depth", f"shape {depth.shape} does not match the axes "
                                                f"({x.shape[0]}, {y.shape[0]})")
    if not np.all(np.isfinite(depth)):
        raise InputError(source, None, "depth", "seabed depths must be finite")


def _cell(axis: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the grid cell holding v and the fraction across it (clamped to the grid)."""
    i = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, axis.shape[0] - 2)
    frac = np.clip((v - axis[i]) / (axis[i + 1] - axis[i]), 0.0, 1.0)
    return i, frac


# ---- the planned path (seed-free geometry) ----------------------------------------------------------------
def _smoothstep(u):
    """Quintic smoothstep, 0 -> 1 on [0, 1] with zero 1st and 2nd derivatives at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass(frozen=True)
class _PlannedPath:
    s: np.ndarray           # arc length of the horizontal path, m
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray         # course = heading, rad, unwrapped
    kappa: np.ndarray       # horizontal curvature dpsi/ds, 1/m
    spiral_start_s: float
    spiral_length: float


def _approach_heading_deg(s: np.ndarray) -> np.ndarray:
    f0, f1 = FIELD_S_M
    bend = -20.0 * _smoothstep((s - (SLOPE_LENGTH_M - 6.0)) / 10.0)
    window = _smoothstep((s - f0) / 4.0) * (1.0 - _smoothstep((s - (f1 - 4.0)) / 4.0))
    meander = MEANDER_AMPLITUDE_DEG * np.sin(2 * np.pi * (s - f0 - 2.0) / MEANDER_WAVELENGTH_M) * window
    final_turn = (SPIRAL_ENTRY_HEADING_DEG - START_HEADING_DEG + 20.0) * _smoothstep((s - (f1 + 1.0)) / 8.0)
    return START_HEADING_DEG + bend + meander + final_turn


def _spiral_curvature(s: np.ndarray, length: float) -> np.ndarray:
    r0, r1 = SPIRAL_RADIUS_M
    radius = r0 + (r1 - r0) * np.clip(s / length, 0.0, 1.0)
    return _smoothstep(s / SPIRAL_CURVATURE_RAMP_M) / radius


def _spiral_length() -> float:
    """Arc length at which the spiral has turned SPIRAL_TURN_DEG."""
    def turn_error(length: float) -> float:
        s = np.linspace(0.0, length, 4001)
        return np.trapezoid(_spiral_curvature(s, length), s) - np.radians(SPIRAL_TURN_DEG)
    return float(brentq(turn_error, 5.0, 200.0, xtol=1e-12))


def planned_path() -> _PlannedPath:
    """The horizontal design path, shifted so the spiral's mean centre of curvature is at VENT_XY."""
    spiral_len = _spiral_length()
    s = np.arange(0.0, APPROACH_LENGTH_M + spiral_len + PLAN_STEP_M / 2, PLAN_STEP_M)
    s[-1] = APPROACH_LENGTH_M + spiral_len
    in_spiral = s > APPROACH_LENGTH_M
    psi_deg = _approach_heading_deg(np.minimum(s, APPROACH_LENGTH_M))
    kappa_spiral = _spiral_curvature(np.maximum(s - APPROACH_LENGTH_M, 0.0), spiral_len) * in_spiral
    psi = np.radians(psi_deg) + cumulative_trapezoid(kappa_spiral, s, initial=0.0)
    kappa = np.gradient(psi, s)
    x = cumulative_trapezoid(np.cos(psi), s, initial=0.0)
    y = cumulative_trapezoid(np.sin(psi), s, initial=0.0)
    # centre of curvature lies to starboard (+90 deg) on a clockwise turn
    settled = in_spiral & (s > APPROACH_LENGTH_M + SPIRAL_CURVATURE_RAMP_M)
    radius = 1.0 / kappa_spiral[settled]
    cx = np.mean(x[settled] + radius * np.cos(psi[settled] + np.pi / 2))
    cy = np.mean(y[settled] + radius * np.sin(psi[settled] + np.pi / 2))
    x += VENT_XY[0] - cx
    y += VENT_XY[1] - cy
    return _PlannedPath(s=s, x=x, y=y, psi=psi, kappa=kappa,
                        spiral_start_s=APPROACH_LENGTH_M, spiral_length=spiral_len)


# ---- seabed generation ------------------------------------------------------------------------------------
def hydrothermal_seabed(seed: int = SITE_SEED) -> Seabed:
    """The seabed of the built-in site: shelf, gentle slope, deposit-field mounds, the vent chimney."""
    rng = np.random.default_rng(seed)
    path = planned_path()
    x0, x1 = path.x.min() - GRID_MARGIN_M, path.x.max() + GRID_MARGIN_M
    y0, y1 = path.y.min() - GRID_MARGIN_M, path.y.max() + GRID_MARGIN_M
    gx = np.arange(np.floor(x0 / GRID_STEP_M), np.ceil(x1 / GRID_STEP_M) + 1) * GRID_STEP_M
    gy = np.arange(np.floor(y0 / GRID_STEP_M), np.ceil(y1 / GRID_STEP_M) + 1) * GRID_STEP_M
    X, Y = np.meshgrid(gx, gy, indexing="ij")

    # gentle slope along the release heading
    h0 = np.radians(START_HEADING_DEG)
    along = (X - path.x[0]) * np.cos(h0) + (Y - path.y[0]) * np.sin(h0)
    depth = SHELF_DEPTH_M + (FIELD_DEPTH_M - SHELF_DEPTH_M) * _smoothstep(along / SLOPE_LENGTH_M)

    # seeded deposit mounds scattered about the field part of the path
    f0, f1 = FIELD_S_M
    s_m = rng.uniform(f0, f1, N_MOUNDS)
    k = np.searchsorted(path.s, s_m)
    lateral = np.clip(rng.normal(0.0, MOUND_LATERAL_SD_M, N_MOUNDS), -6.0, 6.0)
    mx = path.x[k] + lateral * np.cos(path.psi[k] + np.pi / 2)
    my = path.y[k] + lateral * np.sin(path.psi[k] + np.pi / 2)
    mh = rng.uniform(*MOUND_HEIGHT_M, N_MOUNDS)
    ms = rng.uniform(*MOUND_SIGMA_M, N_MOUNDS)
    keep = np.hypot(mx - VENT_XY[0], my - VENT_XY[1]) > MOUND_VENT_CLEARANCE_M
    for cx, cy, h, sd in zip(mx[keep], my[keep], mh[keep], ms[keep]):
        depth -= h * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * sd * sd))

    # small-scale roughness: a few seeded plane waves
    wavelength = rng.uniform(*ROUGHNESS_WAVELENGTH_M, N_ROUGHNESS_MODES)
    direction = rng.uniform(0, 2 * np.pi, N_ROUGHNESS_MODES)
    phase = rng.uniform(0, 2 * np.pi, N_ROUGHNESS_MODES)
    for lam, a, ph in zip(wavelength, direction, phase):
        depth += (ROUGHNESS_M / np.sqrt(N_ROUGHNESS_MODES)) * np.sin(
            2 * np.pi * (X * np.cos(a) + Y * np.sin(a)) / lam + ph)

    # the active vent: a chimney on its own mound
    r2 = (X - VENT_XY[0]) ** 2 + (Y - VENT_XY[1]) ** 2
    for height, sd in (VENT_CHIMNEY, VENT_MOUND):
        depth -= height * np.exp(-r2 / (2 * sd * sd))
    return Seabed(x=gx, y=gy, depth=np.round(depth, ROUND_SEABED), source=f"hydrothermal_seabed(seed={seed})")


# ---- route generation -------------------------------------------------------------------------------------
def _speed_profile(s: np.ndarray, spiral_start: float, spiral_length: float) -> np.ndarray:
    release, slope, field_, spiral0, end = SPEED_PROFILE_MPS
    f0, _ = FIELD_S_M
    return (release + (slope - release) * _smoothstep(s / 6.0)
            + (field_ - slope) * _smoothstep((s - (f0 - 6.0)) / 6.0)
            + (spiral0 - field_) * _smoothstep((s - spiral_start) / 4.0)
            + (end - spiral0) * _smoothstep((s - spiral_start - 0.4 * spiral_length) / (0.6 * spiral_length)))


def _planned_depth(path: _PlannedPath, seabed: Seabed) -> np.ndarray:
    """Terrain following at SURVEY_ALTITUDE_M, blended into the spiral's climb to END_DEPTH_M."""
    bottom = seabed.depth_at(path.x, path.y)
    follow = gaussian_filter1d(bottom - SURVEY_ALTITUDE_M, ALTITUDE_SMOOTHING_M / PLAN_STEP_M, mode="nearest")
    follow = np.minimum(follow, bottom - MIN_PLANNED_ALTITUDE_M)
    u = path.s - path.spiral_start_s
    z_entry = follow[np.searchsorted(path.s, path.spiral_start_s)]
    climb = z_entry + (END_DEPTH_M - z_entry) * _smoothstep(u / path.spiral_length)
    blend = _smoothstep(u / 5.0)
    return (1.0 - blend) * follow + blend * climb


def hydrothermal_route(seabed: Seabed | None = None, seed: int = SITE_SEED,
                       n_points: int = N_ROUTE_POINTS) -> Route:
    """The built-in survey route over ``seabed`` (default: ``hydrothermal_seabed(seed)``)."""
    if seabed is None:
        seabed = hydrothermal_seabed(seed)
    rng = np.random.default_rng(seed + 1)
    path = planned_path()
    z = _planned_depth(path, seabed)
    dz = np.gradient(z, path.s)
    speed = _speed_profile(path.s, path.spiral_start_s, path.spiral_length)
    t = cumulative_trapezoid(np.sqrt(1.0 + dz * dz) / speed, path.s, initial=0.0)

    # planners put more points where the path bends: density grows with |kappa| and |z''|
    d2z = np.abs(np.gradient(dz, path.s))
    density = (1.0 + WAYPOINT_CURVATURE_GAIN * np.abs(path.kappa) * SPIRAL_RADIUS_M[0]
               + WAYPOINT_DEPTH_CURVATURE_GAIN * gaussian_filter1d(d2z, 50) / 0.2)
    mass = cumulative_trapezoid(density, path.s, initial=0.0)
    u = np.arange(n_points, dtype=float)
    u[1:-1] += rng.uniform(-WAYPOINT_JITTER, WAYPOINT_JITTER, n_points - 2)
    s_pts = np.interp(u / (n_points - 1) * mass[-1], mass, path.s)

    def at(values: np.ndarray) -> np.ndarray:
        return np.interp(s_pts, path.s, values)

    return route_from_arrays(np.round(at(t), ROUND_T), np.round(at(path.x), ROUND_XYZ),
                             np.round(at(path.y), ROUND_XYZ), np.round(at(z), ROUND_XYZ),
                             np.round(np.degrees(at(path.psi)), ROUND_YAW), source="builtin:hydrothermal")


# ---- shipped package data (read-only) ------------------------------------------------------------------------
def builtin_seabed() -> Seabed:
    """The shipped seabed (``protocols/data/hydrothermal_seabed.npz``), read via importlib.resources."""
    data = resources.files(_DATA_PACKAGE).joinpath(SEABED_FILE).read_bytes()
    return Seabed.from_npz_bytes(data, source=f"builtin:{SEABED_FILE}")


def builtin_mission_text() -> str:
    """The shipped example mission TOML (``protocols/data/hydrothermal_mission.toml``)."""
    return resources.files(_DATA_PACKAGE).joinpath(MISSION_FILE).read_text(encoding="utf-8")


def builtin_route_text() -> str:
    """The shipped route CSV text (``protocols/data/hydrothermal_route.csv``)."""
    return resources.files(_DATA_PACKAGE).joinpath(ROUTE_FILE).read_text(encoding="utf-8")
