"""The live view (issue 20): the running bus in Foxglove / Lichtblick over the Foxglove
WebSocket protocol (`robovie foxglove`, `robovie up --foxglove`).

* :mod:`.scene` (pure): the 3D scene as plain dicts in the field names of Foxglove's
  well-known schemas (``foxglove.FrameTransform``, ``foxglove.SceneUpdate``), from the bus
  messages and the project's forward kinematics;
* :mod:`.control` (pure): the protocol's parameters and services mapped onto the
  corrector's and the slope estimator's ``robovie/@cmd/...`` queryables;
* :mod:`.server` (the tool): a :class:`robovie.bus.service.Service` named ``foxglove``
  that forwards every ``robovie/**`` key to a ``foxglove-sdk`` WebSocket server;
* ``layout.json``: a ready Foxglove dashboard (:func:`layout_path`).
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

TOOL_NAME = "foxglove"          # its service name: robovie/@status/foxglove, its ACL identity


def layout_path() -> Path:
    """The Foxglove / Lichtblick layout shipped in the package (Layouts → Import)."""
    return Path(str(resources.files("robovie").joinpath("liveview/layout.json")))
