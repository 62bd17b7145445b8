"""The base of the envs that replay a recorded log: the scenario from keywords, the source cut to the episode, what
the truth does not cover reported."""

from __future__ import annotations

from typing import Callable

from ..env import SlamGymEnv, check_false_return_rate, check_gospa_c
from ..kernels import load as load_kernels
from ..scenarios import Scenario
from .source import RecordedSource, episode_frames

__all__ = ["RecordedEnv"]


class RecordedEnv(SlamGymEnv):
    """A :class:`~slam_gym.env.SlamGymEnv` over a recorded source built from a scenario (the data-set envs' base).

    Parameters
    ----------
    make_source : callable ``(scenario, max_frames) -> RecordedSource``, the replay of the log under ``scenario``
        (its field of view) with at most ``max_frames`` frames (None: all)
    scenario : the data set's scenario; the keyword overrides replace its fields
    render_mode, expose_truth, kernels, gospa_c, false_return_rate, p_detect_fn : as
        :class:`~slam_gym.env.SlamGymEnv`
    data_pinned : whether the log's files were verified against pinned digests (recorded as ``data_pinned`` in the
        episode's metrics; None: not recorded)
    overrides : Scenario fields; ``episode_steps`` (default None: the whole log) cuts the log to that many frames,
        and one longer than the log is refused (a ValueError saying how many frames there are)

    The reset ``info`` and the episode's metrics carry ``truth_dropped_frames`` and ``truth_dropped_detections``:
    the frames and detections of the log left out because its truth does not cover them (the source warns of them
    with a :class:`~slam_gym.recorded.TruthCoverageWarning` when it is built).
    """

    def __init__(self, make_source: Callable[[Scenario, int | None], RecordedSource], scenario: Scenario, *,
                 render_mode: str | None = None, expose_truth: bool = False, kernels: str = "auto",
                 gospa_c: float | None = None, false_return_rate: float | None = None, p_detect_fn=None,
                 data_pinned: bool | None = None, **overrides):
        load_kernels(kernels)  # the keywords are checked before the log is read
        check_gospa_c(gospa_c)
        check_false_return_rate(false_return_rate)
        max_frames = episode_frames(overrides.pop("episode_steps", None))
        sc = scenario.replace(**overrides) if overrides else scenario
        source = make_source(sc, max_frames)
        if max_frames is not None and source.n_frames < max_frames:
            raise ValueError(f"Scenario.episode_steps={max_frames}: the log has only {source.n_frames} frames (those "
                             "with a detection in the field of view that the truth covers); ask for at most that "
                             "many, or leave episode_steps out for the whole log")
        self.data_pinned = data_pinned
        super().__init__(sc.replace(episode_steps=source.n_frames), render_mode=render_mode,
                         expose_truth=expose_truth, source=source, kernels=kernels, gospa_c=gospa_c,
                         false_return_rate=false_return_rate, p_detect_fn=p_detect_fn)

    def _coverage(self) -> dict:
        return {"truth_dropped_frames": int(self.source.truth_dropped_frames),
                "truth_dropped_detections": int(self.source.truth_dropped_detections)}

    def episode_metrics(self) -> dict:
        """The metric columns, what the truth does not cover (``truth_dropped_*``) and ``data_pinned`` (0: the log's
        files were read unverified) where the env knows it."""
        out = super().episode_metrics()
        if self.data_pinned is not None:
            out["data_pinned"] = int(self.data_pinned)
        out.update(self._coverage())
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        info.update(self._coverage())  # what the truth does not cover, dropped from the log
        return obs, info
