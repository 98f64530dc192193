"""MuJoCo physics behind the simulated board (issue 8): our own MJCF of the Robovie-X
(:mod:`.mjcf`), the ``Body`` on it (:mod:`.body`, built by :mod:`.factory` for the one board
builder :func:`robovie.sim.factory.build_board`), the scenarios' floors (:mod:`.scenarios`)
and rendering (:mod:`.render`).  Numbers: ``defaults.toml`` beside this file."""
from robovie.physics.mjcf import Floor, build_mjcf, load_physics_config  # noqa: F401
