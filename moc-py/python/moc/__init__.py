"""moc from Python: its environments as Gymnasium envs, its curriculum teachers, its runner.

Everything is built through moc's plugin registry by name and config, so every env and teacher
that ``moc plugins`` lists is reachable here::

    import moc
    env = moc.make("trifinger/reaching")                 # a gymnasium.Env
    venv = moc.make_vec("trifinger/reaching", 8)         # 8 copies stepped in Rust, no GIL
    teacher = moc.teacher("alp-gmm", env=env, seed=0)    # propose() / update() / state()
    env = moc.TeacherWrapper(env, teacher)               # the teacher sets each episode's task

Errors are Python exceptions with moc's one-line messages (a bad config is a ``ValueError``
naming the field and the valid choices).
"""

from ._moc import MAX_REJECTIONS
from .envs import MocEnv, MocVecEnv, TaskRejected, make, make_vec
from .registry import RunResult, load_plugin, plugins, run
from .teachers import Teacher, TeacherWrapper, teacher

__all__ = [
    "MAX_REJECTIONS",
    "MocEnv",
    "MocVecEnv",
    "RunResult",
    "TaskRejected",
    "Teacher",
    "TeacherWrapper",
    "load_plugin",
    "make",
    "make_vec",
    "plugins",
    "run",
    "teacher",
]
