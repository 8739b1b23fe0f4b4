"""grasplog's own learned instance segmenter and type classifier (torch).

Modules (each imports torch, so import them only where a learned stage is built):

- :mod:`~grasplog.pipeline.learned.model`: the network and its :class:`ModelSpec`;
- :mod:`~grasplog.pipeline.learned.inference`: frame → network input, outputs → instances;
- :mod:`~grasplog.pipeline.learned.targets`: training targets and loss;
- :mod:`~grasplog.pipeline.learned.weights`: weights files, sha256 checks, shipped weights
  (this one imports torch only inside its functions).

The stage is ``segment.learned`` (:mod:`grasplog.pipeline.stages.segment_learned`);
training is ``grasplog train segmenter`` (:mod:`grasplog.datasets.training`).
"""

from __future__ import annotations

__all__: list[str] = []
