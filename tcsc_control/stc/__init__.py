"""Bilinear self-tuning control (Chapter 5): bilinear ARX models, RLS identification with the
Sec 5.3 modifications, one-step / two-step / N-step / MIN-MAX bilinear predictive controllers, the
lead-lag prefilter and the self-tuning controller object (Algorithm 5.3)."""
