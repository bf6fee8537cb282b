"""Views of the run time: :class:`RerunView`, a 3-D view of a stream (the body now, the
predicted bodies ahead as ghosts, the truth, the IMU signals and the refinement status) with
rerun, and :func:`filmstrip`, the paper's qualitative figure as a PNG (matplotlib).

Why rerun: it is maintained and open source, made for robotics (URDF models, timelines,
recordings as ``.rrd`` files that a viewer opens later or a live viewer receives), and the
robotics users this project is for often have it already. It is an optional dependency
(``pip install 'pinkp[view]'``), imported only when a :class:`RerunView` is made.
"""

from pinkp.view.filmstrip import evaluation_filmstrip, filmstrip
from pinkp.view.rerun_view import RerunView, check_target
from pinkp.view.skeleton import Skeleton

__all__ = ["RerunView", "Skeleton", "check_target", "evaluation_filmstrip", "filmstrip"]
