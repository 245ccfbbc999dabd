"""The fixed-point formats of the datapath: the one table that the NumPy model
(``golden/fixed/lane.py``) and the HDL (``hdl/lane.py``, through the same graph) read.

``Fmt(width, frac)`` is a signed two's-complement number, value = int * 2**-frac.
Why each width (``docs/datapath.md``, "Error analysis", has the measured errors):

- Geometry (pos, local, rot): the log-likelihood target (0.05 where log L > -50) lets
  the geometry chain add only about 2.5 um at the largest distances that matter (dll/dr
  = r / s_d**2 = 2e4 per metre at 4.9 mm, s_d = 0.5 mm). World positions (p_m, p_e) are
  26 bits over +-8 m, but only their difference is used: the host slides p_e along the
  surface's invariant axes to the point nearest p_m (``host.reanchor``: a plane's
  in-plane position, a cylinder's along its axis), so X - p_e is within the probe's
  reach of the object, and the lane works in ``local`` coordinates (+-LOCAL_MAX per
  axis, farther is FAR) at the same 0.24 um. Rotation entries carry 2**-19 (1e-6 rad,
  0.5 um of lever error at 0.5 m). So a geometry product is one 18 x 18 tile and a
  4-6 bit remainder in logic, where the 26 x 25 bit products over +-8 m took one tile
  and three 8-9 bit tiles of logic. The closed forms' world normal is R_e R_e^T d = d
  less the cylinder's axis part, not R_e n_e (3 products instead of 9).
- Force and moment: 18 fractional bits (4 uN); the pull tail's slope (1/s_phi**2 = 100
  per N) is the binding one. Normalised residues (z-scores: r/s_d, t/s_M, ...) are
  clamped at +-Z_CLAMP by a compare-and-select, not a saturation, so far particles are
  floored and flagged FAR, not counted as overflows. They are 18 bits, so squaring
  takes one 18x18 tile.
- Noise constants (1/sigma, NOISE_FORMATS): run-time registers of the measurement, so
  one bitstream serves every noise model within NOISE_RANGES. Each 1/sigma is an 18-bit
  mantissa in [1, 2) (2**-17 relative) and a 4-bit exponent: the residue is shifted by
  the exponent, clamped at +-Z_CLAMP (|y| > 30 means |z| > 30: FAR) to 18 bits, and
  scaled by the mantissa in one tile, where a 26-bit constant took four. The shifted
  residue's rounding (2**-13, times m < 2) adds at most 2.4e-3 to z^2/2 at z = 10.
- The cone normaliser's table (PHI_LUT_*) is loadable (a SET_TABLE frame); its step
  keeps the rounding error below 0.05 while mu / s_F <= CONE_SLOPE_MAX (the table's
  slope, 1.25 mu / s_F per N, at most, times half a step).
- General quadrics (bisection): the shape is normalised by its smallest semi-axis S
  (|l'| <= 1), the point q' = q / S, and the root parameter u in [0, 1) (mu = u/(1-u),
  lam = mu S**2 ...). P(u) is taken to Bernstein form on the bracket [0, uhi] once
  (``bern_*``: each factor T_j = 1 + u w_j is x + T_j(uhi) y there, with T_j(uhi) in
  [0, 2], so P's coefficients stay below 2**19 for |q'| < 32); then every bisection
  step is de Casteljau at 1/2 (additions only). Near a pole P is tiny where it changes
  sign (2e-13 at the root, 19 mm inside an ellipsoid of 35-74 mm semi-axes next to its
  pole's plane), so P's coefficients and the sums and products that make them (bern_c)
  keep 2**-39: at 2**-36 that point's log L was 0.064 off (the normal through the
  filled p'_k); at 2**-30 for all of the setup its root was 5e-4 off and its log L 0.12.
  a_i (bern_a) keeps 2**-30 (42 bits: two 18 x 18 chunks and 8 bits in logic; at 2**-23
  a log L was 0.063 off), the hard case's fill (qn2) 2**-40. The
  factors' products before a_i (bern_t, bern_h, bern_s) need only 2**-28 (at 2**-44
  the 120,000 particles' errors were the same to the last digit), so they are two
  18 x 18 chunks, not three. A block exponent keeps P's coefficients at the top of their
  words (shifted up together by 16, 8, 4, 2, 1 bits where all fit, and after each step
  doubled at most twice), so a step's words carry relative precision and narrow as the
  bracket closes (BERN_WORD bits, BERN_SHRINK fewer a step, down to BERN_MIN). After
  BISECTION_STEPS steps the chord through P's end values on the bracket (regula falsi,
  bern_e/bern_d/chord: one 22-bit quotient) places u: 12 steps and the chord keep 30
  steps' errors (1.07 um; log L 0.020 with s_d = 0.5 mm), where the bracket's midpoint
  is up to 1.2e-4 off and 20 steps without the chord need 8 more steps of the widest
  words for the same errors; 10 steps and the chord gave 1.10 um and 0.020 (2.5 mm),
  8 steps 37 um. On 8,000 general particles u is within 2.9e-6 of the exact root of the
  same integers, 9e-9 at the median (BERN_WORD 40 put a hard case 5e-6 off, 36 put it
  1.9e-4 off and its log L 0.045). The shape l' (and w) keeps 2**-28: a small l'_i at
  2**-20 (1.3e-5 relative) moved a hard case's root 4e-5 and its log L 0.047.
- Log-likelihood: 10 fractional bits (1e-3) over +-8192; the floor is LL_FLOOR.
"""
from ..model.likelihood import FLAG_DEGENERATE  # noqa: F401 (bit 0 of the flags)
from .dataflow import BOOL, Fmt

FORMATS = {
    # geometry, metres / unitless rotation entries
    "pos": Fmt(26, 22),      # world positions p_m, p_e (re-anchored); p_m - p_e; r, S
    "local": Fmt(23, 22),    # d = X - p_e (|d_i| <= LOCAL_MAX, else FAR), q, q_a, c, radius, c z
    "normal_local": Fmt(24, 22),  # the closed forms' w = d - q_a a (their world normal) or a
    "rot": Fmt(21, 19),      # R_e entries or the fast lane's axis column a; probe axis z = R_m[:, 2]
    "r2": Fmt(46, 44),       # squared distances (m^2, < 2), sqrt input
    # wrench, N and Nm; u = z x f (N)
    "force": Fmt(26, 18),    # f, u, phi, |f_t|, mu phi, F_max
    "force2": Fmt(36, 18),   # |f|^2, phi^2, |f_t|^2
    "moment": Fmt(26, 18),   # m, m - c u
    "normal": Fmt(29, 22),   # n_e and n = R_e n_e (any positive scale, |n| < 64)
    "dot": Fmt(38, 20),      # n . f
    "normal2": Fmt(44, 30),  # |n|^2
    # normalised residues and the log-likelihood
    "zscore_y": Fmt(18, 12),  # a residue times 2**e (1/sigma = m 2**e), clamped to +-Z_CLAMP
    "zscore_wide": Fmt(32, 12),  # r/s_d etc. before the clamp
    "zscore": Fmt(18, 12),   # ... clamped to +-Z_CLAMP (one 18x18 tile to square)
    "zscore2": Fmt(28, 12),  # the sum of their squares
    "ll": Fmt(24, 10),       # log-likelihood terms and the result
    "coef": Fmt(18, 16),     # mu, the friction coefficient
    # general quadrics: normalised shape and the bisection
    "inv_scale": Fmt(26, 16),  # 1/S (S >= MIN_SCALE)
    "qn": Fmt(32, 26),       # q' = q / S, |q'| < 32
    "shape": Fmt(30, 28),    # l' = l S^2, |l'| <= 1
    "w": Fmt(32, 28),        # 2 l' and w = 2 sigma l' - 1 in [-3, 1]
    "recip_shape": Fmt(28, 20),  # 1 / l'_k, the pole axis's (<= ASPECT_MAX**2)
    "qn2": Fmt(52, 40),      # l'_i p'_i^2 and p'_k^2 of the hard case's fill (< 1024)
    "bern_a": Fmt(42, 30),   # a_i = l'_i q'_i^2 (< 1024) and f(q'): 2 chunks and 8 bits
    "u": Fmt(34, 32),        # the root parameter u in [0, 1)
    "u_acc": Fmt(62, 60),    # ... the bracket's left end uhi s (s: the steps' choices), the chord's offset
    "t": Fmt(34, 30),        # T = 1 + u w in (0, 2) on the bracket; 1 - u
    # P(u) on [0, uhi] in Bernstein form: x = 1 - s, y = s, u = uhi s
    "bern_t": Fmt(32, 28),   # t_j = T_j(uhi) in [0, 2], o^2
    "bern_o": Fmt(34, 32),   # o = 1 - uhi, exact (uhi is on u's grid): two chunks, not three
    "bern_h": Fmt(35, 28),   # t_j + t_k, t_j t_k (< 4), their squares' coefficients (< 32), e1-e3
    "bern_s": Fmt(37, 28),   # the coefficients of prod_j (x + t_j y)^2 (< 256)
    "bern_c": Fmt(59, 39),   # sum_i a_i (...) and P's coefficients c_m (< 2**19): 3 chunks and 8 bits
    "bern_n": Fmt(56, 36),   # c_m after the block exponent (the largest in [2**18, 2**19))
    "bern_w": Fmt(62, 36),   # c_m 60 / C(6, m) (< 2**25)
    "bern_e": Fmt(20, 18),   # P's end values b_0, b_6 on the last bracket (block-scaled: < 2)
    "bern_d": Fmt(21, 18),   # b_0 - b_6
    "chord": Fmt(22, 20),    # s = b_0 / (b_0 - b_6) in [0, 1]: the chord's zero in the bracket
    "pn": Fmt(32, 26),       # p' = q' (1 - u) / T, the closest point normalised
    "kind": Fmt(4, 0, signed=False),
    "axis": Fmt(2, 0, signed=False),
    "bool": BOOL,
}


#: The noise constants' formats (measurement registers). Each 1/sigma that scales a
#: residue is m 2**(k + e0): an 18-bit mantissa m in [1, 2) and a 4-bit exponent k
#: (NOISE_SCALES' e0 per constant), so the residue is shifted by k (``Graph.shl``) and
#: scaled in one 18 x 18 tile; 2**-17 relative.
NOISE_FORMATS = {
    **{f"m_{s}": Fmt(18, 16) for s in ("sd", "sm", "sf", "sphi")},
    **{f"k_{s}": Fmt(4, 0, signed=False) for s in ("sd", "sm", "sf", "sphi")},
    "corr_c": Fmt(26, 18),    # sqrt(2) s_n / s_M, per m (the tip moment's correction): < 128
}
#: (noise-model sigma, e0) of each scaled constant: e0 = floor(log2(1 / sigma's high))
NOISE_SCALES = {"sd": ("distance", 5), "sm": ("torque", -3), "sf": ("force", -5),
                "sphi": ("pull_force", -4)}
#: (low, high) of each noise-model sigma (the prior file's ``noise`` keys) the formats
#: take; ``golden.fixed.host.check_noise`` names any that falls outside.
NOISE_RANGES = {"distance": (1e-4, 0.02), "torque": (5e-3, 5.0), "force": (0.05, 30.0),
                "pull_force": (0.01, 10.0), "friction": (0.0, 1.0)}


LOCAL_MAX = 0.5        # m: |X - p_e| per axis beyond this: the particle is FAR
Z_CLAMP = 30.0         # |z-score| beyond this: the particle is FAR (0.5 z^2 > 450)
LL_FLOOR = -1024.0     # the log-likelihood saturates here (flagged FAR)
MIN_SCALE = 0.008      # m: smallest semi-axis a general quadric may have
ASPECT_MAX = 8.0       # largest/smallest semi-axis of a general quadric
FILL_BELOW = 2.0**-3   # the hard case: fill p'_k from the surface when T_k is below this
PHI_LUT_STEP_LOG2 = -3  # the cone normaliser's table: phi in steps of 1/8 N
PHI_LUT_SIZE = 512      # ... over [0, 64) N
CONE_SLOPE_MAX = 0.6    # largest friction / s_F (per N) the table's step serves
BISECTION_STEPS = 12   # default number of bisection steps (then a chord step: bisection._chord)
BERN_INT = 1           # the bisection's Bernstein coefficients, block-scaled, lie in (-2, 2)
BERN_WORD = 44         # ... in words of this many bits at the first step,
BERN_SHRINK = 1        # ... this many fewer a step (the bracket's own precision),
BERN_MIN = 18          # ... down to this

# Flag bits of every evaluation; bit 0 is the float model's FLAG_DEGENERATE.
FLAG_OVERFLOW = 2      # some value saturated
FLAG_FAR = 4           # a residue beyond Z_CLAMP or log L below LL_FLOOR: floored
FLAG_UNSUPPORTED = 8   # a general quadric outside MIN_SCALE / ASPECT_MAX: floored
