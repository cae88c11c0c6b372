"""The differential IK: one QP per control cycle turns task targets into a joint velocity.

:mod:`wbc.ik.differential` states the QP and holds its result types and settings;
:class:`NativeIK` builds and solves it in one call of the compiled kernel (``_ik_kernel.cpp``), with
the built-in tasks and limits computed in C++ and tasks or limits written in Python joining the same
QP. May import ``tasks`` and ``robots`` only.
"""

from wbc.ik.differential import IKInfo, IKResult, IKStatus
from wbc.ik.native import NativeIK

__all__ = ["IKInfo", "IKResult", "IKStatus", "NativeIK"]
