"""The Pipeline: builds the configured stages and runs them on one observation.

``Pipeline.run`` is a pure function of the observation and the config: no clock, no
global state. Latency is measured with a monotonic counter and returned beside the
outputs (it goes to ``grasplog.timing``, never into identity or diffs).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from grasplog.errors import PipelineError
from grasplog.pipeline.base import StageSkipped, instance_image
from grasplog.pipeline.config import PipelineConfig, default_config
from grasplog.pipeline.registry import SLOTS, get_stage
from grasplog.types import ArmCommand, Grasp, JointTrajectory, Observation, PipelineOutput, StageStatus

__all__ = ["Pipeline", "pin_threads"]


def pin_threads(threads: int) -> None:
    """Pin OpenCV's and numpy's BLAS thread counts (torch stages pin their own when built).

    Outputs are bit-identical only at a fixed thread count, so the count comes from the
    config (``pipeline.threads``) and is recorded with it.
    """
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(threads)
    cv2.setRNGSeed(0)
    threadpool_limits(limits=threads)


class Pipeline:
    """The chain of DESIGN.md §5, built from a resolved :class:`PipelineConfig`."""

    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.config = config if config is not None else default_config()
        pin_threads(self.config.context.threads)
        self._stages: dict[str, Any] = {}
        for stage in self.config.stages:
            info = get_stage(stage.slot, stage.impl)
            self._stages[stage.slot] = info.factory(stage.params, self.config.context)
        self._check_classifier_fits_segmenter()

    def _check_classifier_fits_segmenter(self) -> None:
        """A classifier fitted on one segmenter's masks (classify.fused) refuses another's."""
        check = getattr(self._stages["classify"], "bind_segmenter", None)
        if callable(check):
            get = getattr(self._stages["segment"], "model_info", None)
            check(tuple(get()) if callable(get) else ())

    @property
    def segmenter(self) -> Any:
        return self._stages["segment"]

    def model_info(self) -> tuple[tuple[str, str], ...]:
        """(model name, sha256) of every learned part in use."""
        info: list[tuple[str, str]] = []
        for slot in SLOTS:
            get = getattr(self._stages[slot], "model_info", None)
            if callable(get):
                info.extend(get())
        return tuple(info)

    def run(
        self, observation: Observation, *, timer: Callable[[], int] = time.perf_counter_ns
    ) -> PipelineOutput:
        """Every stage's output for ``observation``, stamped with its colour stamp."""
        status: list[tuple[str, StageStatus, str]] = []
        latency: list[tuple[str, int]] = []
        stamp = observation.stamp_ns

        def call(slot: str, fn: Callable[[], Any]) -> Any:
            start = timer()
            try:
                result = fn()
            except StageSkipped as skip:
                status.append((slot, "skipped", skip.reason))
                latency.append((slot, timer() - start))
                return None
            except PipelineError:
                raise
            except Exception as err:
                msg = f"stage {slot} ({self.config.stage(slot).impl}) failed on the frame stamped {stamp} ns: {type(err).__name__}: {err}"
                raise PipelineError(msg) from err
            latency.append((slot, timer() - start))
            status.append((slot, "ok", ""))
            return result

        def skip_rest(slots: tuple[str, ...], reason: str) -> None:
            status.extend((slot, "skipped", reason) for slot in slots)

        segmented = call("segment", lambda: self._stages["segment"].segment(observation))
        if segmented is None:
            skip_rest(SLOTS[1:], "segment was skipped")
            return PipelineOutput(stamp_ns=stamp, status=tuple(status), latency_ns=tuple(latency))
        instances = instance_image(segmented)
        detections = call("classify", lambda: self._stages["classify"](observation, segmented)) or segmented
        refined_dets = call("refine", lambda: self._stages["refine"](observation, detections)) or detections
        refined = instance_image(refined_dets)
        depths = call("depth", lambda: self._stages["depth"](observation, refined_dets))
        candidates = None
        target: Grasp | None = None
        trajectory: JointTrajectory | None = None
        commands: tuple[ArmCommand, ...] = ()
        if depths is None:
            skip_rest(("grasp", "locate", "plan"), "depth was skipped")
        else:
            candidates = call("grasp", lambda: self._stages["grasp"](observation, refined_dets, depths))
            if candidates is None:
                skip_rest(("locate", "plan"), "grasp was skipped")
            else:
                located = call("locate", lambda: self._stages["locate"](observation, candidates))
                if located is None:
                    target = candidates.target()
                    skip_rest(("plan",), "locate was skipped")
                else:
                    candidates, target = located
                    if target is None or target.pose_base is None:
                        skip_rest(("plan",), "no located target to plan for")
                    else:
                        planned = call("plan", lambda: self._stages["plan"](observation, target))
                        if planned is not None:
                            trajectory, commands = planned
        return PipelineOutput(
            stamp_ns=stamp,
            detections=detections,
            instances=instances,
            refined=refined,
            object_depths=depths,
            candidates=candidates,
            target=target,
            trajectory=trajectory,
            commands=commands,
            status=tuple(status),
            latency_ns=tuple(latency),
        )
