"""The differential IK: one QP per control cycle turns task targets into a joint velocity.

:class:`NativeIK` builds and solves it in one call of the compiled kernel (``_ik_kernel.cpp``);
:class:`DifferentialIK` is the same QP in numpy. May import ``tasks`` and ``robots`` only.
"""

from wbc.ik.differential import DifferentialIK, IKInfo, IKResult, IKStatus
from wbc.ik.native import NativeIK

__all__ = ["DifferentialIK", "IKInfo", "IKResult", "IKStatus", "NativeIK"]
