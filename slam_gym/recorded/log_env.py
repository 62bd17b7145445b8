"""A recorded log as an environment: :class:`RecordedLogEnv` (``SlamGym/RecordedLog-v0``) replays a
:class:`~slam_gym.recorded.RecordedLog`, given or registered in the data directory, with your models."""

from __future__ import annotations

from .. import models
from .env import RecordedEnv
from .log import RecordedLog, log_scenario
from .manifest import load_registered

__all__ = ["RecordedLogEnv"]


class RecordedLogEnv(RecordedEnv):
    """Your own recorded log as an env (``SlamGym/RecordedLog-v0``).

    Description
    -----------
    The frames of a :class:`RecordedLog` replayed through :class:`~slam_gym.env.SlamGymEnv`: each step is one frame
    with at least one detection in the field of view; the inputs between frames are the logged samples, held from
    sample to sample (zero-order hold) for the motion model; added clutter (``clutter_rate``, 0 unless given) is
    drawn from the env's generator, uniform in range and bearing over the field of view. The detections are range
    and bearing (the field of view and the clutter are drawn in those); the sensor model (yours, or
    :class:`~slam_gym.models.RangeBearingSensor`) predicts them.

    Ground truth: the log's (``true_poses``, ``landmarks``, ``origins``). Without ``origins`` each real detection
    gets the identity of a reference EKF-SLAM run on the log (:class:`~slam_gym.recorded.ReferenceAssociations`), as
    on Victoria Park: TPR then measures agreement with that run, and TNR the rejection of the added clutter.

    Observation Space, Action Space, Rewards
    ----------------------------------------
    Those of :class:`~slam_gym.env.SlamGymEnv` under the scenario (``max_measurements``, ``n_candidates``).

    Episode End
    -----------
    ``terminated`` after the log's last frame, or after ``episode_steps`` steps (more than the log has is refused).

    Arguments
    ---------
    ``log``: a :class:`RecordedLog`, or the name of a log registered in the data directory's manifest
    (:func:`slam_gym.recorded.register_log`; its models and settings come from there, and a keyword given here
    replaces a setting); ``motion_model`` (default :class:`~slam_gym.models.VelocityMotion`), ``sensor_model``
    (default :class:`~slam_gym.models.RangeBearingSensor`); ``data_dir`` (the manifest's folder, default
    ``SLAM_GYM_DATA``); ``allow_import``: a registered log whose manifest names a model as ``module:Class`` imports
    that module, and so runs its code, only with ``allow_import=True``; ``episode_steps``, ``gospa_c``,
    ``false_return_rate`` (default: added clutter plus :attr:`RecordedLog.own_false_rate`), ``p_detect_fn``,
    ``render_mode``, ``expose_truth``, ``kernels`` as :class:`~slam_gym.env.SlamGymEnv`; and any
    :class:`~slam_gym.scenarios.Scenario` field (the filter's model: ``range_noise``, ``bearing_noise``,
    ``control_noise``, ``p_detect``, ``max_range``, ... over :func:`log_scenario`).

    Version History
    ---------------
    v0: first release.
    """

    def __init__(self, log: RecordedLog | str | None = None, motion_model=None, sensor_model=None, *, data_dir=None,
                 allow_import: bool = False, render_mode: str | None = None, expose_truth: bool = False,
                 kernels: str = "auto", **keywords):
        if not isinstance(allow_import, bool):
            raise ValueError(f"allow_import must be a bool, got {allow_import!r}")
        pinned = None
        if log is None:
            raise ValueError("SlamGym/RecordedLog-v0 needs a log: log=NAME (a log registered in the data directory, "
                             "slam_gym.recorded.register_log; `slam-gym list` names them) or log=RecordedLog(...)")
        if isinstance(log, str):
            entry = load_registered(log, data_dir, allow_import=allow_import)
            log, pinned = entry.log, True
            motion_model = entry.motion_model if motion_model is None else motion_model
            sensor_model = entry.sensor_model if sensor_model is None else sensor_model
            keywords = {**entry.settings, **keywords}
        elif not isinstance(log, RecordedLog):
            raise ValueError(f"log must be a RecordedLog or the name of a registered log, got {type(log).__name__}")
        motion_model = models.VelocityMotion() if motion_model is None else motion_model
        sensor_model = models.RangeBearingSensor() if sensor_model is None else sensor_model
        for what, model, needs in (("motion_model", motion_model, "predict"), ("sensor_model", sensor_model,
                                                                               "measure")):
            if not callable(getattr(model, needs, None)):
                raise ValueError(f"{what} must have a {needs}() method (slam_gym.models), got {model!r}")
        self.log = log
        env_keys = ("gospa_c", "false_return_rate", "p_detect_fn")
        env_kw = {k: keywords.pop(k) for k in env_keys if k in keywords}

        def make_source(sc, max_frames):
            return log.source(sc, motion_model, sensor_model, max_frames)

        super().__init__(make_source, log_scenario(log, motion_model),
                         render_mode=render_mode, expose_truth=expose_truth, kernels=kernels, data_pinned=pinned,
                         **env_kw, **keywords)
