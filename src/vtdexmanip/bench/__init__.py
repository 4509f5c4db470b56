"""Benchmark grids on Ray (`vtdex bench`) and the paper's tables and figures from run folders (`vtdex report`)."""
