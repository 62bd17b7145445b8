"""Scenario presets: frozen, validated dataclasses; one per registered env id.

A scenario fixes the world generator, the path, the sensor, the noise and the back-end settings. Overrides go through
``gym.make(env_id, **kwargs)`` or :meth:`Scenario.replace`; unknown keys are refused.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from . import paths, resources

__all__ = ["Scenario", "PRESETS", "get_preset", "MDA_FIG7_DENSITIES"]

#: clutter densities [m^-2] of the Fig. 7 sweep of the MDA paper as reproduced here
MDA_FIG7_DENSITIES = (0.0025, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03)

_WORLDS = ("random", "phd_synthetic", "recorded")
_PATHS = ("circle", "waypoints", "controls", "recorded")
_MOTIONS = ("ackermann", "velocity")
_CLUTTER_MODELS = ("area", "range_bearing")
_PD_MODELS = ("constant", "linear")
_GOSPA_TRUTH = ("observed", "all")


def _is_real(v) -> bool:
    """A real number (Python or numpy), not a bool or a string."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a simulated episode and the back-end that plays it.

    Units: metres, radians, seconds. Field groups: world, path, vehicle and odometry noise, sensor, clutter and
    moving objects, back-end, observation, resources.

    Paths (:mod:`slam_gym.paths`): the circle repeats, so an episode longer than one lap drives lap after lap; a
    waypoint path is open and ends at the frame that reaches its last waypoint, and an ``episode_steps`` beyond that
    is refused (the message gives the path's length in frames); the ``"controls"`` path lasts as long as the world
    file's controls.
    """

    name: str
    # ---- world ---------------------------------------------------------------------------------------------
    world: str = "random"  # "random": uniform landmarks in `world_box`; "phd_synthetic": read from the data dir
    n_landmarks: int = 10
    world_box: tuple[float, float, float, float] = (-25.0, 25.0, -25.0, 25.0)  # xmin, xmax, ymin, ymax [m]
    # ---- path ----------------------------------------------------------------------------------------------
    path: str = "circle"  # "circle" (laps), "waypoints" (pure pursuit, ends at the last) or "controls" (the file's)
    circle_radius: float = 20.0  # [m]
    waypoints: tuple[tuple[float, float], ...] = ()
    speed: float = 2.0  # nominal speed [m/s]
    initial_pose: tuple[float, float, float] = (0.0, -20.0, 0.0)
    dt: float = 0.1  # frame period [s]
    # the circle laps for as long as an episode asks; a waypoint path ends at its last waypoint, which bounds this
    episode_steps: int = 628  # frames in an episode = env steps (one lap of the circle at 2 m/s)
    # ---- vehicle and odometry ------------------------------------------------------------------------------
    motion: str = "ackermann"  # "ackermann" (control: speed, steering) or "velocity" (control: speed, turn rate)
    wheelbase: float = 2.5  # [m] (ackermann)
    max_steering: float = 0.5  # [rad] (ackermann path follower)
    control_noise: tuple[float, float] = (0.5, 0.05)  # std of the odometry: speed [m/s], steering [rad] or w [rad/s]
    pose_noise: tuple[float, float, float] = (1e-3, 1e-3, 1e-4)  # std of a small additive pose noise in the filter
    # ---- sensor --------------------------------------------------------------------------------------------
    range_noise: float = 0.1  # [m]
    bearing_noise: float = float(np.deg2rad(0.5))  # [rad]
    max_range: float = 20.0  # [m]
    half_fov: float = float(np.pi / 2)  # [rad]
    p_detect: float = 0.9
    p_detect_model: str = "constant"  # "constant": p_detect in view; "linear": p_detect (1 - r / max_range)
    thin_after_noise: bool = False  # PHD generator: noise on every return, then every return kept w.p. p_detect
    # ---- clutter and moving objects ------------------------------------------------------------------------
    clutter_model: str = "area"  # "area": uniform in the footprint area; "range_bearing": uniform in r and b
    clutter_density: float = 0.02  # [m^-2] ("area") ; the Poisson mean is density * footprint area
    clutter_rate: float | None = None  # Poisson mean per frame; overrides density * area when given
    moving_object_density: float = 0.0  # [m^-2] over the world box; Poisson count drawn at reset
    moving_object_radius: float = 0.5  # [m], occludes landmarks behind it
    moving_object_speed: float = 1.0  # std of the initial velocity per axis [m/s]
    moving_object_accel: float = 0.5  # Brownian velocity: std of the velocity change per second [m/s^2]
    # ---- back-end ------------------------------------------------------------------------------------------
    gate_probability: float = 0.99  # chi-square gate on the squared Mahalanobis distance, 2 dof
    max_deferral: int = 2  # frames a measurement may wait before it must be decided
    confirm_after: int = 3  # consecutive associated frames that confirm a tentative landmark (0: no tentative stage)
    # ---- observation and reward ----------------------------------------------------------------------------
    max_measurements: int = 64  # measurement slots of the observation / action
    n_candidates: int = 4  # gated candidate landmarks per slot
    defer_cost: float = 0.1  # reward cost of one deferral
    gospa_truth: str = "observed"  # final-map GOSPA against the landmarks seen at least once, or "all"
    # ---- resources -----------------------------------------------------------------------------------------
    # the ceiling of the up-front memory estimates (slam_gym.resources); a setting over it is refused when the
    # scenario is made, and passing a larger value (gym.make(id, memory_limit_gb=8)) allows it on purpose
    memory_limit_gb: float = 0.5  # [GB = 1e9 bytes]

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"Scenario.{name}: {why}, got {getattr(self, name)!r}")

        for name, options in (
            ("world", _WORLDS), ("path", _PATHS), ("motion", _MOTIONS), ("clutter_model", _CLUTTER_MODELS),
            ("p_detect_model", _PD_MODELS), ("gospa_truth", _GOSPA_TRUTH),
        ):
            if getattr(self, name) not in options:
                bad(name, f"must be one of {options}")
        for name in ("dt", "speed", "wheelbase", "max_range", "half_fov", "range_noise", "bearing_noise",
                     "circle_radius", "max_steering", "moving_object_radius", "memory_limit_gb"):
            v = getattr(self, name)
            if not (_is_real(v) and np.isfinite(v) and v > 0):
                bad(name, "must be a finite number > 0")
        for name in ("clutter_density", "moving_object_density", "moving_object_speed", "moving_object_accel",
                     "defer_cost"):
            v = getattr(self, name)
            if not (_is_real(v) and np.isfinite(v) and v >= 0):
                bad(name, "must be a finite number >= 0")
        if self.clutter_rate is not None and not (_is_real(self.clutter_rate) and np.isfinite(self.clutter_rate)
                                                  and self.clutter_rate >= 0):
            bad("clutter_rate", "must be None or a finite number >= 0")
        if not (_is_real(self.p_detect) and 0.0 < self.p_detect <= 1.0):
            bad("p_detect", "must be a number in (0, 1]")
        if not (_is_real(self.gate_probability) and 0.0 < self.gate_probability < 1.0):
            bad("gate_probability", "must be a number in (0, 1)")
        # the tuple fields: numbers, all finite (a NaN passes every comparison below and poisons the whole run)
        for name in ("world_box", "control_noise", "pose_noise", "initial_pose"):
            v = getattr(self, name)
            if not (isinstance(v, (tuple, list)) and all(_is_real(e) and np.isfinite(e) for e in v)):
                bad(name, "must be a tuple of finite numbers")
        if not (isinstance(self.waypoints, (tuple, list)) and all(
                isinstance(w, (tuple, list)) and len(w) == 2 and all(_is_real(e) and np.isfinite(e) for e in w)
                for w in self.waypoints)):
            bad("waypoints", "must be a tuple of (x, y) pairs of finite numbers")
        if self.half_fov > np.pi:
            bad("half_fov", "must be at most pi")
        for name, low in (("n_landmarks", 0), ("episode_steps", 1), ("max_deferral", 0), ("confirm_after", 0),
                          ("max_measurements", 1), ("n_candidates", 1)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= low):
                bad(name, f"must be an integer >= {low}")
        if len(self.world_box) != 4 or not (self.world_box[0] < self.world_box[1] and self.world_box[2] < self.world_box[3]):
            bad("world_box", "must be (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax")
        if len(self.control_noise) != 2 or min(self.control_noise) < 0:
            bad("control_noise", "must be two standard deviations >= 0")
        if len(self.pose_noise) != 3 or min(self.pose_noise) <= 0:
            bad("pose_noise", "must be three standard deviations > 0")
        if len(self.initial_pose) != 3:
            bad("initial_pose", "must be (x, y, heading)")
        if self.path == "waypoints" and len(self.waypoints) < 2:
            bad("waypoints", "a waypoint path needs at least two points")
        if self.path == "controls" and self.world != "phd_synthetic":
            bad("path", "'controls' comes with a world file (world='phd_synthetic')")
        resources.check_memory(self)  # before anything is built that grows with the fields (the path below too)
        if self.path == "waypoints":  # an open path: it ends at its last waypoint
            frames = paths.waypoint_frames(self, self.episode_steps)
            if frames < self.episode_steps:
                raise ValueError(paths.waypoint_path_ended(self, frames))

    # ---- derived quantities -----------------------------------------------------------------------------------
    @property
    def gate(self) -> float:
        """Chi-square gate on d2 (2 dof)."""
        return float(chi2.ppf(self.gate_probability, 2))

    @property
    def footprint_area(self) -> float:
        """Area of the sensor's field of view [m^2]."""
        return self.half_fov * self.max_range**2

    @property
    def expected_clutter(self) -> float:
        """Poisson mean of the clutter count per frame (before thinning)."""
        if self.clutter_rate is not None:
            return float(self.clutter_rate)
        return self.clutter_density * self.footprint_area

    @property
    def filter_clutter_density(self) -> float:
        """Clutter density [m^-2] handed to agents: the Poisson mean over the footprint area.

        With ``thin_after_noise`` the generator also thins clutter by p_detect; like the PHD-SLAM 3.0 code
        (lambda_c = 5 / (0.5 pi 150^2)), the density handed to the filters is the un-thinned one.
        """
        return self.expected_clutter / self.footprint_area

    @property
    def R(self) -> np.ndarray:
        return np.diag([self.range_noise**2, self.bearing_noise**2])

    @property
    def Q(self) -> np.ndarray:
        return np.diag(np.square(self.control_noise))

    def replace(self, **changes) -> "Scenario":
        """A copy with some fields changed; unknown names raise ValueError listing the valid ones."""
        valid = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise ValueError(f"unknown scenario parameter(s) {unknown}; valid: {sorted(valid - {'name'})}")
        for k, v in list(changes.items()):  # accept lists and arrays where tuples are stored (JSON / CLI friendliness)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            if isinstance(v, list):
                changes[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        return dataclasses.replace(self, **changes)


_MDA_WAYPOINTS = ((15.0, 15.0), (85.0, 15.0), (85.0, 50.0), (15.0, 50.0), (15.0, 85.0), (85.0, 85.0))

# MDA paper scenario II: 100 x 100 m, 100 random landmarks, the noise of scenario I; a fixed waypoint path.
_MDA_DENSE = Scenario(
    name="MdaDense",
    n_landmarks=100,
    world_box=(0.0, 100.0, 0.0, 100.0),
    path="waypoints",
    waypoints=_MDA_WAYPOINTS,
    speed=3.0,
    initial_pose=(15.0, 15.0, 0.0),
    episode_steps=900,
)

PRESETS: dict[str, Scenario] = {
    # MDA paper scenario I: 20 m circle, ten random landmarks, clutter 0.02 m^-2.
    "MdaCircle": Scenario(name="MdaCircle"),
    "MdaDense": _MDA_DENSE,
    # MDA paper scenario III: the scenario II world with moving objects (Brownian velocity) that occlude and return.
    "MdaDynamic": dataclasses.replace(_MDA_DENSE, name="MdaDynamic", clutter_density=0.005,
                                      moving_object_density=0.005),
    # PHD-SLAM 3.0 synthetic world (specs/phd-slam-3.md): the world file's 160 landmarks and 4000 controls.
    "PhdSynthetic": Scenario(
        name="PhdSynthetic",
        world="phd_synthetic",
        n_landmarks=160,
        world_box=(250.0, 1250.0, 250.0, 1250.0),
        path="controls",
        speed=1.0,
        initial_pose=(300.0, 400.0, float(np.deg2rad(-5.0))),
        dt=1.0,
        episode_steps=4000,
        motion="velocity",
        control_noise=(0.8, float(np.deg2rad(0.5))),
        range_noise=0.8,
        bearing_noise=float(np.deg2rad(0.3)),
        max_range=150.0,
        half_fov=float(np.pi / 2),
        p_detect=0.95,
        thin_after_noise=True,
        clutter_model="range_bearing",
        clutter_rate=5.0,
        gate_probability=1.0 - 1e-9,
        max_measurements=32,
        gospa_truth="all",
    ),
}


def get_preset(name: str) -> Scenario:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scenario preset {name!r}; known: {sorted(PRESETS)}") from None
