"""Chapter 4: multimachine NMPC, LQR on the PSP design model, coordinated NMPC + LQR policies."""
