"""What a trained encoder keeps: linear state probes, background invariance, and the toy-task protocol.

* :mod:`~sb3_dsr.analysis.linear_probe`: ridge probes on standardised latents, normalised MSE, cross-fits,
  the background variance share (numpy only);
* :mod:`~sb3_dsr.analysis.toy_probe`: the probe protocol on the toy point-mass task;
* on DistractingDMC (docs/evidence.md): :mod:`~sb3_dsr.analysis.dmc_states` (the true dm_control state of a
  frame), :mod:`~sb3_dsr.analysis.rollouts` (episodes with their states, re-rendered behind other videos),
  :mod:`~sb3_dsr.analysis.runs` (finding and loading a trained model), :mod:`~sb3_dsr.analysis.invariance`
  (the background-invariance score), :mod:`~sb3_dsr.analysis.state_set` (the fixed state set of a task) and
  :mod:`~sb3_dsr.analysis.state_matched` (the measures on it), :mod:`~sb3_dsr.analysis.probe` (the probe's
  command line), :mod:`~sb3_dsr.analysis.tsne` (the t-SNE figure) and :mod:`~sb3_dsr.analysis.reread` (the
  state-matched measures of saved t-SNE latents).
"""

from sb3_dsr.extras import require_extra

require_extra("research", "sb3_dsr.analysis (the probes of trained encoders)")
