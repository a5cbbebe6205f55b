"""The modal-superposition motion model: kept under this name for existing code; it lives
in :mod:`vgjax.joint.motion` (the joint fit's first part)."""

from vgjax.joint.motion import modal_response, motion, poles

__all__ = ["poles", "modal_response", "motion"]
