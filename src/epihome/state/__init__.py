"""State stage: analytic essential matrices, state reading, and the virtual target view."""

from epihome.state.essential import (
    CheiralityVote,
    cheirality_pose,
    epipolar_residuals,
    essential_between,
    essential_ct,
    essential_cv,
    essential_from_poses,
    essential_tv,
    is_planar,
    is_upright,
    relative_pose,
)
from epihome.state.reading import (
    CtState,
    CvState,
    fix_sign_cheirality,
    initial_state_from_E_ct,
    read_cv,
    state_from_E_cv,
)
from epihome.state.virtual_target import (
    DEFAULT_MIN_ANGLE_DEG,
    VirtualTarget,
    build_virtual_target,
    epipolar_line_angle_deg,
    project_virtual_view,
    transfer_points,
    virtual_target_from_state,
)

__all__ = [
    "DEFAULT_MIN_ANGLE_DEG",
    "CheiralityVote",
    "CtState",
    "CvState",
    "VirtualTarget",
    "build_virtual_target",
    "cheirality_pose",
    "epipolar_line_angle_deg",
    "epipolar_residuals",
    "essential_between",
    "essential_ct",
    "essential_cv",
    "essential_from_poses",
    "essential_tv",
    "fix_sign_cheirality",
    "initial_state_from_E_ct",
    "is_planar",
    "is_upright",
    "project_virtual_view",
    "read_cv",
    "relative_pose",
    "state_from_E_cv",
    "transfer_points",
    "virtual_target_from_state",
]
