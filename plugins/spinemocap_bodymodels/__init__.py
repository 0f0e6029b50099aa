"""Built-in body models for the MoSh-style fit: ``anny`` (default) and ``smplx`` (your SMPL-family files)."""
