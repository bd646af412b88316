"""The compiled half of :class:`sacmoe.SAC` and :class:`sacmoe.SACMoE` (use those).

torch is imported first: the extension links the libtorch of the installed torch wheel, and
with torch loaded the process holds exactly one libtorch.
"""

import torch  # noqa: F401  (loads the libtorch the extension links)

from ._agents import Model, __version__, eval_seeds  # noqa: E402

__all__ = ["Model", "__version__", "eval_seeds"]
