"""Device code (Warp kernels and functions), importable as ``wpcanode.kernels``. No torch here."""
