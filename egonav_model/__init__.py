"""EgoNav model: windows of ego-frame states and visual memory, the VAE, the diffusion model.

Built so far: the ego frame E(t) and the 9-number state of SPEC §5 (`egonav_model.ego`).
"""

from __future__ import annotations

from .ego import ego_frame, ortho6d_to_rotation, to_ego_states

__all__ = ["ego_frame", "ortho6d_to_rotation", "to_ego_states"]
