"""The diagnosis's acceptance thresholds and step counts, and how they were
calibrated (experiments/calibrate_diagnose.py).
"""

from __future__ import annotations

# Acceptance thresholds, calibrated on effect-free synthetic logs by
# experiments/calibrate_diagnose.py (its JSONs in experiments/results/): on 12
# random rigs (60 s, the correction forced) the best candidate improved the
# validation loss by at most 0.046 %, the learned correction by at most 0.063 %,
# and the strongest residual pattern left had |z| = 2.8; on 40 more
# (--catalogue-only, seeds 6000..6039) the best candidate by at most 0.092 %
# (90th percentile 0.043 %), and the strongest pattern had |z| = 4.22 since
# position and twist are binned in sixths by direction too (2.98 in thirds
# alone; calibrate_diagnose_catalogue_sixths.json). The first catalogue effect
# must improve the validation loss (relative) by ACCEPT_REL, five times the
# largest of those 52; a second effect, and an effect kept beside the learned
# correction, by SECOND_REL (each model there is already a fit of a mismatch,
# whose leftovers a wrong effect can absorb, and no calibration covers that);
# the correction (many more parameters) by CORRECTION_REL. Each sits well above
# what noise gave, for margin over the rigs the calibration did not draw.
# (ACCEPT_REL was 1 % through blind run 8, which missed 0.052 N of asymmetric
# friction at a gain of 0.96 %.) The correction is tried when a pattern with
# |z| > STRUCTURE_Z remains: that decides only whether it is fitted, not whether
# it is accepted, so it sits where real mismatches are and noise sometimes
# passes it (one of those 40 logs, at 4.22: the correction gained 0.023 %);
# at 5 a 0.54 N sticky stretch of blind run 16 (30 % to gain) went unfitted.
ACCEPT_REL = 0.005
SECOND_REL = 0.01
CORRECTION_REL = 0.05
STRUCTURE_Z = 4.0
# Screening leaders refitted in full before the first effect is chosen. Two
# through session 27: pair_benchmark_run9.json's case 6 (strand friction, mu_s
# 0.0615, beside a 13 ms delay) screened a stiffening +19.9 %, the delay
# +18.6 %, strand friction +15.6 %; the friction, third, was never refitted,
# so the floating step could not put it in the stiffening's place, and the
# delay alone was named.
REFIT_LEADERS = 3
REFIT_TOP = 2  # the second effect's best pairs refitted in full
# ... each if its screening gain (window states held) passes REFIT_REL: screening
# understates the gain (blind run 10: a 716 1/m stiffening screened at 0.4 %,
# 0.8 % refitted; blind run 16: another screened at 0.2 %, under the bar then,
# half of ACCEPT_REL, refitted 0.71 %), and on the 52 effect-free logs it
# never passed 0.092 %. The second effect's REFIT_TOP best pairs are refitted
# past it too (and the pairs with the first's other leaders, whatever they screened).
REFIT_REL = 0.0015
CORRECTION_STEPS = 40  # Levenberg-Marquardt steps of the chosen correction's full refit
REPORT_Z = 5.0
# A channel predicted with an RMS error above half its spread: the baseline
# itself is suspect (seen once in a blind run: a stuck-load optimum, k_s and f_c
# an order of magnitude off, that fit the training span to the noise).
POOR_NRMSE = 0.5
# The same check on the training span, predicted from the data's states alone
# (the fit's window corrections off), before any effect is tried: above it the
# baseline is fitted again along a second path (`_unhidden.unhidden`). The
# stuck-load optimum of the motor-Coulomb test case: 0.42 on the force, the
# true optimum's channels 0.016-0.048.
HIDDEN_NRMSE = 0.2
# A load channel whose standard deviation over the validation span is under
# STILL_RATIO times its noise: a perfect model's nrmse there is over 1/STILL_RATIO
# and the validation loss mostly that noise (a warning; the decisions stay the
# contract's). experiments/still_load.py (still_load.json): on 30 random rigs of
# the blind benchmark's kind with its closed-loop multisine the smallest ratios
# were 12.7 (force) and 166 (position), none warned; with open-loop 3 V steps on
# the same rigs 15 of 30 warned (down to 0.93 and 2.0). On one step log whose
# force's ratio was 1.7 a 0.245 V dead band, refitted to 0.2449 V, halved the
# twist's error but lost 5.7 % on the validation loss through the load position,
# and asymmetric friction that was not there won 2.9 %.
STILL_RATIO = 2.5
