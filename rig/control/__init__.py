"""The control laws: the adaptive force law (paper Figure 6), the position loop, and loop design."""
