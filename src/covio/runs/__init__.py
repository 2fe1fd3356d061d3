"""The run layer: every way covio runs a learner over sequences, and the one layout it writes.

* :class:`SequenceRecord` (per-frame poses, timestamps, ground truth, log rows, timing; saved
  and restored mid-sequence), :func:`sequence_metrics` (the one evaluation of a sequence) and
  :func:`write_sequence_folder` (the one writer of a sequence folder, the layout that
  ``covio evaluate`` / ``covio report`` read) — :mod:`covio.runs.record`;
* :func:`run_learner_on`: the synchronous learner over one sequence — :mod:`covio.runs.sequence`;
* :class:`AdaptRun`: resumable runs over sequences in order (``covio adapt``, ``covio run``
  without ``--async``), state in :class:`RunProgress` + :meth:`covio.online.Learner.save`
  generations — :mod:`covio.runs.adapt`;
* :class:`RealtimeRun`: the asynchronous predictor + learner on schedule (``covio run
  --async``) — :mod:`covio.runs.realtime`;
* :func:`transfer_matrix`: the paper's Table 1 (``covio transfer``) — :mod:`covio.runs.transfer`;
* :func:`run_demo`: the demo experiment (``covio demo``) — :mod:`covio.runs.demo`.

Sequence specs (``synth:DOMAIN[:drive=D][:seed=S][:frames=N]`` or a path) are opened by
:func:`covio.specs.open_sequences`.
"""

from covio.runs.adapt import AdaptRun, RunProgress, learner_metrics
from covio.runs.demo import DemoSettings, run_demo
from covio.runs.realtime import RealtimeRun, playback_record
from covio.runs.record import SequenceRecord, sequence_metrics, write_sequence_folder
from covio.runs.sequence import run_learner_on, step_frames
from covio.runs.transfer import transfer_matrix

__all__ = [
    "AdaptRun",
    "DemoSettings",
    "RealtimeRun",
    "RunProgress",
    "SequenceRecord",
    "learner_metrics",
    "playback_record",
    "run_demo",
    "run_learner_on",
    "sequence_metrics",
    "step_frames",
    "transfer_matrix",
    "write_sequence_folder",
]
