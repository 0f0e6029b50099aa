"""Camera calibration: from a board recording (board, bundle) and refinement from the tape (refine)."""
