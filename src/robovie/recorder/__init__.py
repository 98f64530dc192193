"""Recorder core (issue 7): MCAP recording, inspection, export, replay, offline runs and
plots. Pure file logic: no Zenoh here (the service and CLI live in robovie.stages.recorder and robovie.cli.rec).

Channel layout: :mod:`robovie.recorder.layout`.
"""
# The names are loaded on first use (PEP 562), each from its module: the recorder service
# needs the writer, the live view the layout, `rec info` the reader; importing every module
# here cost each of them the offline pipeline and the reader (~0.1 s of CPU per start).
_FROM = {"topic_for": "layout",
         "PipelineError": "offline", "replay_pipeline": "offline",
         **dict.fromkeys(("ReadReport", "ReadResult", "RecMessage", "export_csv", "format_info", "iter_decoded",
                          "iter_messages", "read_messages", "rec_info", "recording_files"), "reader"),
         "SeqTracker": "seqtrack", "format_summary": "seqtrack",
         "Player": "replay", "key_matches": "replay", "run": "replay",
         "McapRecorder": "writer", "RecorderError": "writer", "build_metadata": "writer"}


def __getattr__(name: str):
    mod = _FROM.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib
    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_FROM})


__all__ = ["McapRecorder", "RecorderError", "build_metadata", "SeqTracker",
           "format_summary", "read_messages", "iter_messages", "iter_decoded",
           "recording_files", "rec_info", "format_info", "export_csv", "RecMessage",
           "ReadReport", "ReadResult", "topic_for", "Player", "run", "key_matches",
           "replay_pipeline", "PipelineError"]
