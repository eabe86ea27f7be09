"""Helpers shared by the algorithms, the rl-zoo3 integration and the experiment tools."""
