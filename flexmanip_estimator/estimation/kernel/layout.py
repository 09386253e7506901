"""Where each piece of the estimator's state lives in the kernel's preallocated arrays.

The state is one tuple of arrays (:data:`STATE_T`), built by ``kernel/api.py`` and passed to every
kernel; nothing is allocated per message. Offsets are module constants, which numba freezes at
compile time.

``F`` (float64) and ``I`` (int64) hold the scalars and small vectors; the rest are tables:
``P`` (13, 13) the error-state covariance; ``NTF``/``NTI`` the bank of white-noise trackers;
``PK``/``PF`` the pending mocap queue (keys, payloads) sorted by (stamp, rank, seq); ``AT``/``AM``
the model's accelerations μ̇ since the anchor; ``RPT``/``RPF`` the last 16 poses (contact_point.auto);
``RES``/``USED`` the last marker residuals; ``CF``/``CI`` the settings; ``WK`` scratch memory.
"""

from __future__ import annotations

from numba import types

from flexmanip_estimator.estimation.kernel.jit import f8_1, f8_2, i8_1, i8_2

# ---- error state (13): δθ, δ(a, b), δω, δ(ȧ, ḃ), δP_C
TH, AB, W, ABD, PC = 0, 3, 5, 8, 10
NX = 13

# ---- a mean (State): R row-major 9, ab 2, ω 3, (ȧ, ḃ) 2, P_C 3
M_R, M_AB, M_W, M_ABD, M_PC = 0, 9, 11, 14, 16
M_SIZE = 19
M_FLOATS = 16  # the "float form" without P_C (head of the F/T chain)

# ---- F: floats
F_X = 0  # the filter's mean
F_ANC = F_X + M_SIZE  # the anchor (mean at the last correction)
F_HEAD = F_ANC + M_SIZE  # the mean at the newest F/T stamp (16 floats, P_C is the anchor's)
F_QSCALE = F_HEAD + M_FLOATS  # process-noise scale (innovation whiteness)
F_C0 = F_QSCALE + 1  # per pose-innovation component (6): mean square of the normalised innovation
F_C1 = F_C0 + 6  # (6): mean lag-1 product
F_RHO = F_C1 + 6  # (6): their ratios, sorted (scratch of the trimmed mean)
F_EPREV = F_RHO + 6  # previous normalised pose innovation (6)
F_TENSION = F_EPREV + 6  # the link tension of the last solve, N
F_CP = F_TENSION + 1  # fusion's contact point P_C (given, or from the first markers)
F_LASTQ = F_CP + 3  # last applied pose quaternion (4), hemisphere reference of the noise tracker
# the F/T smoother: value, rate, covariance (p00, p01, p11), q, whiteness (c0, c1, e_prev), q bounds
F_SM_X = F_LASTQ + 4
F_SM_V = F_SM_X + 6
F_SM_P00 = F_SM_V + 6
F_SM_P01 = F_SM_P00 + 6
F_SM_P11 = F_SM_P01 + 6
F_SM_Q = F_SM_P11 + 6
F_SM_C0 = F_SM_Q + 6
F_SM_C1 = F_SM_C0 + 6
F_SM_E = F_SM_C1 + 6
F_SM_QMIN = F_SM_E + 6
F_SM_QMAX = F_SM_QMIN + 6
F_SM_OUT = F_SM_QMAX + 6  # the last filtered wrench
# outputs of the last wrench: λ (3), λ_b (3), μ̇ (8), cond, tip z, τ (6), R_o (3)
F_OUT_LAM = F_SM_OUT + 6
F_OUT_LAMB = F_OUT_LAM + 3
F_OUT_MD = F_OUT_LAMB + 3
F_OUT_COND = F_OUT_MD + 8
F_OUT_EZ = F_OUT_COND + 1
F_OUT_TAU = F_OUT_EZ + 1
F_OUT_POS = F_OUT_TAU + 6
F_OUT_X = F_OUT_POS + 3  # the mean of the estimate (19)
# the F/T fault gate (smoother.py): the previous raw packet (6), each channel's first held value (6)
F_FG_RAW = F_OUT_X + M_SIZE
F_FG_Z0 = F_FG_RAW + 6
# λ's uncertainty (fusion.py: lam_cov): ∂λ_b/∂(δθ, δ(a, b), δω, δ(ȧ, ḃ), τ_b) (3 x JAC_N row-major, body axes),
# the covariance of the last estimate (3 x 3 row-major, world axes, N²), its state part and wrench part (3 x 3 each,
# body axes), scratch memory
JAC_N = 16
F_JAC = F_FG_Z0 + 6
F_OUT_LCOV = F_JAC + 3 * JAC_N
F_LCOV_X = F_OUT_LCOV + 9
F_LCOV_Z = F_LCOV_X + 9
# λ's covariance matching (fusion.cm_scale): the pose innovations' noise share Σ r_i / S_ii averaged as F_C0 is
# (< 0: no pose yet), and the variance of the NIS terms about their pooled average Σ F_C0 (filter.update_pose)
F_CM_R = F_LCOV_Z + 9
F_CM_V = F_CM_R + 1
# the markers' model error (filter.update_markers, eq. MK): the running mean of the marker innovations' excess over
# H P Hᵀ + σ_m² per axis, m² (the link's shape beyond the first mode)
F_MK_EX = F_CM_V + 1
# the pose's model error (filter.update_pose, eq. PE): the robust running mean of the pose innovations' excess over
# H P Hᵀ + σ² per axis, position (m²) and rotation (rad²), learned from every pose, gated out or not
F_PE_P = F_MK_EX + 1
F_PE_R = F_PE_P + 1
F_PE_RUN = F_PE_R + 1  # (2): the excesses summed over the current run of gated-out poses (seed eq. PE at a re-init)
F_POSE_DT = F_PE_RUN + 2  # s: the last normal pose interval (fusion.twist_sigmas after a restart); 0: none yet
F_SG_WK = F_POSE_DT + 1
F_SIZE = F_SG_WK + 96

# ---- I: ints (flags are 0/1; stamps in ns)
I_HAS_X = 0  # the filter has a state
I_PC_FREE = 1  # P_C estimated (markers seen) or held
I_POSE_OUTLIERS = 2
I_MARKER_OUTLIERS = 3
I_POSE_REJECT_RUN = 4
I_UPDATES = 5
I_HAS_EPREV = 6
I_SEQ = 7  # queue sequence number
I_HAS_ANCHOR = 8
I_T_ANCHOR = 9
I_HAS_HEAD = 10
I_T_HEAD = 11
I_HAS_FT = 12
I_NEWEST_FT = 13
I_HAS_POSE = 14
I_NEWEST_POSE = 15
I_LAG = 16  # the mocap lag in use, ns
I_HAS_CP = 17
I_MARKERS_SEEN = 18
I_POSE_UPDATES = 19
I_HAS_LASTPOSE = 20
I_T_LASTPOSE = 21
I_HAS_LASTQ = 22
I_WARM = 23
I_WARM_DIRTY = 24
I_LATE = 25  # counters of /diagnostics
I_REINIT = 26
I_INFEASIBLE = 27
I_GAP_RESTARTS = 28
I_PQ_HEAD = 29  # pending queue: first row, number of rows
I_PQ_LEN = 30
I_ACC_HEAD = 31  # accelerations: first row, number of rows
I_ACC_LEN = 32
I_DL_HEAD = 33  # arrival delays ring: next slot, number kept
I_DL_LEN = 34
I_RP_HEAD = 35  # recent poses ring: next slot, number kept
I_RP_LEN = 36
I_SM_HAS_T = 37  # the smoother has a last stamp
I_SM_T = 38
# the F/T fault gate: per channel the stamp its held run started (0: none), its length, 1 if structural
I_FG_RUN_T = 39
I_FG_RUN_N = I_FG_RUN_T + 6
I_FG_RUN_S = I_FG_RUN_N + 6
I_FG_HAS_RAW = I_FG_RUN_S + 6
I_FG_DIFFRUN = I_FG_HAS_RAW + 1  # consecutive packets that differed from the one before on every channel
I_FG_STALE = I_FG_DIFFRUN + 1  # inside a run of exact repeats
I_FG_HELD = I_FG_STALE + 1  # bit mask of the channels held (predicted) at the last sample
# its counters (/diagnostics): channel samples rejected as spikes, packets all zero / exact repeats /
# with a non-finite channel / with a channel at the sensor's range, real steps confirmed, estimates predicted
# across held channels, the longest rejected run (ns), structural runs longer than the burst (no estimate)
I_FC_SPIKE = I_FG_HELD + 1
I_FC_ZERO = I_FC_SPIKE + 1
I_FC_REPEAT = I_FC_ZERO + 1
I_FC_NAN = I_FC_REPEAT + 1
I_FC_SAT = I_FC_NAN + 1
I_FC_STEPS = I_FC_SAT + 1
I_FC_PREDICTED = I_FC_STEPS + 1
I_FC_LONGEST = I_FC_PREDICTED + 1
I_FC_LOST = I_FC_LONGEST + 1
I_JAC_N = I_FC_LOST + 1  # columns of F_JAC computed since the filter (re)started (JAC_N: complete)
I_JAC_COL = I_JAC_N + 1  # the next column refreshed (round robin)
I_LCOV_BAD = I_JAC_COL + 1  # estimates whose covariance was not finite (the previous one kept; /diagnostics)
I_LCOV_FRESH = I_LCOV_BAD + 1  # 1: F_OUT_LCOV is the last estimate's own (0: the previous one kept)
I_JAC_T = I_LCOV_FRESH + 1  # the anchor stamp of the last full Jacobian (CI_JAC_MODE 1)
I_JAC_TICK = I_JAC_T + 1  # F/T samples since the last column refreshed (CI_JAC_MODE 0)
I_SIZE = I_JAC_TICK + 1

# ---- CF / CI: settings (EstimatorConfig and the rig), written by api.py, read by the kernels
CF_LINK_LENGTH = 0  # rig.link_length (the reach rule of initialise)
CF_WARM_RATE = 1
CF_WARM_ANG = 2
CF_WARM_CP = 3
CF_CP_SIGMA = 4
CF_MOCAP_LAG = 5  # s; < 0 measured online
CF_COND_MAX = 6
CF_RS = 7  # the F/T sensor's rotation in body (9) and position (3)
CF_RPOS = 16
CF_PC_GIVEN = 19  # the given P_C (3)
CF_L_INIT = 22  # link length + root z (the initial covariance of (a, b))
CF_BIAS = 23  # the tare bias (6), sensor frame
CF_REF = 29  # what the model's input is taken relative to (6): the bias, or a running tare's mean
CF_ROOT_Z = 35  # the link root's body z (contact_point.auto's reach check)
CF_HANG_T = 36  # the rig's hanging weight, N (the tension the filter starts from)
CF_FG_K = 37  # the F/T gate: k (sigmas of the smoother's innovation)
CF_FG_RATE = 38  # per channel: the fastest change a sample may add beyond the prediction, per s (6)
CF_FG_RANGE = 44  # per channel: |raw| at or above this is out of the sensor's range (6)
CF_SIZE = 50

CI_MAX_AGE = 0  # max_input_age, ns
CI_LAG_CAP = 1  # round(mocap_lag_max * 1e9)
CI_CP_AUTO = 2
CI_SMOOTHING = 3
CI_N_MARKERS = 4
CI_TIP_INDEX = 5  # the marker with the largest arclength (contact_point.auto)
CI_LAG_FIXED = 6  # 1: mocap_lag >= 0 (given), 0: measured online
CI_LAG0 = 7  # the lag at start, ns (round(mocap_lag * 1e9), or 0)
CI_FG_ON = 8  # the F/T fault gate is on
CI_FG_BURST = 9  # the longest run of held samples rejected as a fault, ns (a longer one is a real step)
CI_JAC_MODE = 10  # λ's Jacobian (fusion.lam_cov): 0 a column every JAC_EVERY samples, 1 all at each correction
CI_SIZE = 11

# ---- capacities
PQ_CAP = 4098  # pending mocap samples
PQ_KEEP = 4096  # kept when nothing drives the filter (no F/T for seconds)
ACC_CAP = 8200  # accelerations since the anchor
ACC_KEEP = 8192  # kept before the anchor is moved to the head
AC_TAU, AC_X, ACC_W = 8, 14, 30  # AM row: μ̇ (8) | τ it was solved with (6) | the mean it was solved at (16)
DL_CAP = 256  # arrival delays over which the lag's maximum is taken
RP_CAP = 16  # recent poses
PK_T, PK_RANK, PK_SEQ, PK_KIND = 0, 1, 2, 3  # key columns; kinds below (rank = kind: same-stamp order)
KIND_POSE, KIND_MARKERS, KIND_TWIST = 0, 1, 2
PF_POS, PF_ROT, PF_QUAT = 0, 3, 12  # pose payload: position, R (9), quaternion (4)
PF_WORLD, PF_V, PF_WW = 0, 1, 4  # twist payload: world flag, v (3), ω (3)

# ---- noise trackers (NTF row: var (6) | history (4 x 6) | var0 (6) | alpha; NTI row: k, per_channel, n, len, t (4))
NT_VAR, NT_HIST, NT_VAR0, NT_ALPHA, NTF_WIDTH = 0, 6, 30, 36, 37
NT_K, NT_PER, NT_N, NT_LEN, NT_T, NTI_WIDTH = 0, 1, 2, 3, 4, 8
NT_POS, NT_QUAT, NT_FT, NT_MARKER0 = 0, 1, 2, 3  # tracker rows: pose position, quaternion, F/T, markers...

# ---- wrench outcome codes (the reasons of Estimator's rejections, or 0)
R_OK = 0
R_AWAITING_CP = 1
R_NO_POSE = 2
R_WARMING_UP = 3
R_TOO_OLD = 4
R_STALE_POSE = 5
R_ILL = 6  # the model refused the state (ModelError) or cond > cond_max
R_NON_FINITE = 7
R_FT_FAULT = 8  # the F/T sensor kept failing (non-finite, zero, frozen or out of range) for longer than a burst
REASON_NAMES = ("", "awaiting_contact_point", "no_pose", "warming_up", "too_old", "stale_pose",
                "ill_conditioned", "non_finite", "ft_fault")

STATE_T = types.Tuple((
    f8_1, i8_1, f8_2,  # F, I, P
    f8_2, i8_2,  # NTF, NTI
    i8_2, f8_2,  # PK, PF
    i8_1, f8_2,  # AT, AM
    i8_1, f8_2,  # RPT, RPF (t; pos 3 + R 9)
    f8_1, i8_1,  # RES, USED
    f8_1, i8_1,  # CF, CI
    f8_1, i8_1,  # WK (scratch), DL (arrival delays)
))
S_F, S_I, S_P, S_NTF, S_NTI, S_PK, S_PF, S_AT, S_AM, S_RPT, S_RPF, S_RES, S_USED, S_CF, S_CI, S_WK, S_DL = range(17)

# ---- packing: one call passes four arrays. The state is two buffers, SF (float64) and SI (int64); SI starts
# with a header of (offset, d0, d1) per member of STATE_T, in its order (offsets into SF or SI by the
# member's dtype). The model's tuple (MODEL_T) likewise: MF (float64) and its header MI.
S_IS_FLOAT = (True, False, True, True, False, False, True, False, True, False, True, True, False, True, False, True,
              False)
S_HEADER = 3 * len(S_IS_FLOAT)
M_MEMBERS = 10
