"""Recorder core (issue 7): MCAP recording, inspection, export, replay, offline runs and
plots. Pure file logic: no Zenoh here (the service and CLI live in robovie.stages.recorder and robovie.cli.rec).

Channel layout: :mod:`robovie.recorder.layout`.
"""
from .layout import topic_for
from .offline import PipelineError, replay_pipeline
from .reader import (ReadReport, ReadResult, RecMessage, export_csv, format_info,
                     iter_decoded, iter_messages, read_messages, rec_info, recording_files)
from .seqtrack import SeqTracker, format_summary
from .replay import Player, key_matches, run
from .writer import McapRecorder, RecorderError, build_metadata

__all__ = ["McapRecorder", "RecorderError", "build_metadata", "SeqTracker",
           "format_summary", "read_messages", "iter_messages", "iter_decoded",
           "recording_files", "rec_info", "format_info", "export_csv", "RecMessage",
           "ReadReport", "ReadResult", "topic_for", "Player", "run", "key_matches",
           "replay_pipeline", "PipelineError"]
