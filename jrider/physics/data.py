"""Numbers of the default rider model, each with its provenance.

Units here are the sources' (kg, kg cm^2, cm, deg, N); :mod:`jrider.physics.model` converts to SI.

Sources
-------
[seed]   Arslan (2014), "Biomechanical modelling of a horse rider", METU; Appendix A. Its data
         are McConville et al. (1980) for a medium-size male aviator (seed ref. [21]).
[deLeva] de Leva, P. (1996). Adjustments to Zatsiorsky-Seluyanov's segment inertia
         parameters. J. Biomech. 29(9), 1223-1230. Table 4, males: longitudinal CoM position
         in % of segment length from the proximal endpoint named.
[Winter] Winter, D. A. (2009). Biomechanics and Motor Control of Human Movement, 4th ed.,
         Table 4.1 (Dempster 1955): foot CoM 0.50 of lateral malleolus -> head of metatarsal II.
[assume] A modelling assumption of jrider, stated where it is made.

Sitting heights (cm above the seat, i.e. above saddle marker M4; the seed puts M4, hip
joint A, C1 and L5 on one vertical line, seed §4.3.1):
    A    8.4   = thigh clearance sitting / 2 (seed Table A.19 #126, 16.8 cm): the hip joint
                 centre lies at mid-thickness of the thigh                       [seed+assume]
    L5  22.4   = waist height sitting (seed Table A.20 #136, navel)     [seed; navel ~ L4/L5]
    T1  68.4   = cervicale height sitting (seed Table A.15 #34)                         [seed]
    T12 34.7   = T1 - trunk length; trunk = suprasternale height - tenth rib height
                 = 146.2 - 112.5 = 33.7 (seed Tables A.19 #122, #123)                   [seed]
    CS1 76.8   = T1 + anterior neck length 8.4 (seed Table A.14 #7)                     [seed]
    top 93.7   = sitting height (seed Table A.18 #116)                                  [seed]
    acromion 61.6 = elbow rest height 25.4 + shoulder-elbow length 36.2
                 (seed Tables A.16 #50, A.18 #114)                                      [seed]
"""
from __future__ import annotations

import math

LINK_NAMES = (
    "saddle_pelvis", "thigh", "shank", "foot", "abdomen", "trunk",
    "upper_arm", "forearm", "hand", "neck", "head",
)
JOINT_NAMES = ("A", "B", "C", "L5", "T12", "D", "E", "F", "T1", "CS1")
# Parent link of each link, 0-based (link 1 = index 0 is the base). Seed Fig. 4.3.
LINK_PARENT = (-1, 0, 1, 2, 0, 4, 5, 6, 7, 5, 9)
# Joint j connects LINK_PARENT[j + 1] (parent) to link j + 1 (child).
BILATERAL_LINKS = ("thigh", "shank", "foot", "upper_arm", "forearm", "hand")

# --- Mass [kg] and planar principal moment of inertia I_YY about the CoM [kg cm^2]. ---
# Seed Tables A.1-A.11 (McConville et al. 1980). The Y axis is normal to the sagittal plane
# and the stated principal-axis rotations are about Y, so I_YY is the planar inertia.
SEGMENT_MASS_KG = {
    "pelvis": 11.8,     # Table A.5
    "thigh": 9.8,       # Table A.9
    "shank": 3.8,       # Table A.10
    "foot": 1.0,        # Table A.11
    "abdomen": 2.4,     # Table A.4
    "trunk": 24.9,      # Table A.3
    "upper_arm": 2.0,   # Table A.6
    "forearm": 1.4,     # Table A.7
    "hand": 0.5,        # Table A.8
    "neck": 1.1,        # Table A.2
    "head": 4.2,        # Table A.1
}
SEGMENT_IYY_KGCM2 = {
    "pelvis": 1028.0,   # Table A.5
    "thigh": 1652.0,    # Table A.9
    "shank": 606.0,     # Table A.10
    "foot": 44.0,       # Table A.11
    "abdomen": 99.0,    # Table A.4
    "trunk": 3857.0,    # Table A.3
    "upper_arm": 141.0, # Table A.6
    "forearm": 90.0,    # Table A.7
    "hand": 11.0,       # Table A.8
    "neck": 22.0,       # Table A.2
    "head": 235.0,      # Table A.1
}

# --- Segment lengths [cm] (proximal joint -> distal joint or end). ---
FOOT_INSTEP_CM = 19.9          # seed Table A.17 #78: back of heel -> ball of foot
ANKLE_HEIGHT_CM = 7.1          # seed Table A.18 #86: lateral malleolus height
SEGMENT_LENGTH_CM = {
    # thigh = trochanteric height - lateral femoral epicondyle height (Tables A.19 #131, A.18 #85)
    "thigh": 94.6 - 51.0,
    # shank = lateral femoral epicondyle height - lateral malleolus height (Table A.18 #85, #86)
    "shank": 51.0 - 7.1,
    # foot: ankle C -> ball of foot C'. [assume] the ankle centre sits above the back of the
    # heel at malleolus height, so C->C' = hypot(instep length, malleolus height).
    "foot": math.hypot(FOOT_INSTEP_CM, ANKLE_HEIGHT_CM),
    # abdomen L5 -> T12, trunk T12 -> T1 (sitting heights above)
    "abdomen": 34.7 - 22.4,
    "trunk": 68.4 - 34.7,
    "upper_arm": 36.2,          # shoulder-elbow length, Table A.18 #114
    "forearm": 30.2,            # elbow-wrist length, Table A.16 #51
    "hand": 49.3 - 30.2,        # forearm-hand length - elbow-wrist length, Table A.16 #57, #51
    "neck": 8.4,                # anterior neck length, Table A.14 #7
    "head": 93.7 - 76.8,        # sitting height - CS1 height
}
HIP_HEIGHT_CM = 16.8 / 2.0     # A above M4 (see module docstring)
L5_HEIGHT_CM = 22.4            # L5 above M4
SHOULDER_ON_TRUNK_CM = 61.6 - 34.7   # D along the trunk axis from T12 (acromion height - T12)

# --- CoM position along each link's u1 axis, fraction of the segment length from the
# proximal joint. ---
COM_FRACTION = {
    "thigh": 0.4095,            # [deLeva] HJC -> KJC, 40.95 %
    "shank": 0.4459,            # [deLeva] KJC -> LMAL, 44.59 %
    "foot": 0.50,               # [Winter] malleolus -> metatarsal II head, 0.50
    "abdomen": 1.0 - 0.4502,    # [deLeva] middle trunk XYPH -> OMPH 45.02 % from XYPH (= T12 end)
    "trunk": 1.0 - 0.5066,      # [deLeva] upper trunk SUPR -> XYPH 50.66 % from SUPR (= T1 end)
    "upper_arm": 0.5772,        # [deLeva] SJC -> EJC, 57.72 %
    "forearm": 0.4574,          # [deLeva] EJC -> WJC, 45.74 %
    # [deLeva] hand WJC -> MET3 79.00 %; [assume] MET3 at 45 % of wrist -> fingertip length.
    "hand": 0.79 * 0.45,
    "neck": 0.50,               # [assume] uniform segment
    # [deLeva] head VERT -> CERV 50.02 % from the vertex: CoM at 93.7 - 0.5002 (93.7 - 68.4)
    # = 81.04 cm above the seat, i.e. 4.24 cm above CS1 (76.8 cm).
    "head": (93.7 - 0.5002 * (93.7 - 68.4) - 76.8) / (93.7 - 76.8),
}
# Pelvis CoM height above M4 [cm]: [deLeva] lower trunk OMPH -> MIDH, 61.15 % from the
# omphalion (navel, 22.4 cm) toward the mid-hip point (8.4 cm).
PELVIS_COM_HEIGHT_CM = 22.4 - 0.6115 * (22.4 - HIP_HEIGHT_CM)

# --- Saddle (seed §4.3.1 models it as a rectangle; its size and mass are not given). ---
# [assume] a general-purpose leather saddle of 7 kg (typical 5-9 kg), a 50 cm x 10 cm
# rectangle hanging below the seat (M4 on its top face), uniform density.
SADDLE_MASS_KG = 7.0
SADDLE_LENGTH_CM = 50.0
SADDLE_HEIGHT_CM = 10.0
# Stirrup bar K in link-1 coordinates [cm] (u1 forward, u2 down). [assume] under the front
# of the seat: 15 cm forward of and 5 cm below M4.
STIRRUP_BAR_CM = (15.0, 5.0)

# --- External loads (seed §5.3). ---
STIRRUP_FORCE_N = 260.0        # seed §5.3.1.1 (iv), ref. [25]: normal to the sole at the ball
KNEE_FRICTION_N = 8.8          # seed §5.3.1.1 (ii), ref. [13]: on the thigh at B, along +x
REIN_FORCE_N = 3.53            # seed §5.3 (rein tension) on the hand along its u1 axis

# --- Joint-angle offsets (docs/design.md, "Frames, signs and units"): phi_child = phi_parent
# + theta + offset; -90 deg at L5 (abdomen zero = upright), +90 deg at D (upper-arm zero =
# perpendicular to the trunk, pointing forward).
JOINT_OFFSET_DEG = (0.0, 0.0, 0.0, -90.0, 0.0, 90.0, 0.0, 0.0, 0.0, 0.0)

# --- Limits. Torque [N m]: seed Table A.12, symmetric. Angles [deg]: seed Table A.13 with
# min/max swapped in some rows: jrider sorts each pair. ---
TORQUE_LIMIT_NM = (100.0, 100.0, 80.0, 100.0, 100.0, 80.0, 100.0, 80.0, 50.0, 100.0)
ANGLE_LIMITS_DEG_RAW = (   # (as printed "max", as printed "min") per joint, Table A.13
    (-20.0, 180.0), (-20.0, 130.0), (-140.0, -40.0), (-60.0, 90.0), (-70.0, 90.0),
    (-90.0, 140.0), (-150.0, 0.0), (-60.0, 60.0), (-50.0, 60.0), (-50.0, 60.0),
)
ANGLE_LIMITS_DEG = tuple((min(p), max(p)) for p in ANGLE_LIMITS_DEG_RAW)

# --- Default posture and boundary rates: seed Table A.21. ---
POSTURE_DEG = (51.0, 69.0, -110.0, 0.0, 0.0, 70.0, -35.0, 0.0, 0.0, 0.0)
BOUNDARY_RATE = 0.5            # rad/s, seed Table A.21
BOUNDARY_ACCELERATION = 0.5    # rad/s^2, seed Table A.21
PERIOD_S = 1.2                 # sitting-trot period, seed Table A.21 / Appendix A.6
GRAVITY = (0.0, 9.81)          # m/s^2, world frame (y down)
