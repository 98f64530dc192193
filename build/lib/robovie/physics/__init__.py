"""MuJoCo physics behind the simulated board (issue 8): our own MJCF of the Robovie-X
(:mod:`.mjcf`), the ``Body`` on it (:mod:`.body`), the board factory
(:func:`build_physics_board`), the in-process lockstep runner (:mod:`.lockstep`) and
rendering (:mod:`.render`).  Numbers: ``defaults.toml`` beside this file."""
from robovie.physics.mjcf import Floor, build_mjcf, load_physics_config  # noqa: F401


def build_physics_board(*args, **kw):
    """See :func:`robovie.physics.factory.build_physics_board`."""
    from robovie.physics.factory import build_physics_board as f
    return f(*args, **kw)
