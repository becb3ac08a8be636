"""GTM T2 geometry and moment reference (SPEC §3). Native values in ft, SI beside them."""
import numpy as np

from models.units import FT

S_FT2 = 5.9018                    # reference wing area [ft^2]
DYNAMIC_SCALE = 0.055             # the T2 is a 5.5 % dynamically scaled twin jet (SPEC, header)
CBAR_FT = 0.9153                  # mean aerodynamic chord [ft]
B_FT = 6.8488                     # span [ft]
X_LE_MAC_FT = 4.5462              # leading edge of the MAC aft of the ARS origin [ft]

S = S_FT2 * FT**2                 # [m^2]
CBAR = CBAR_FT * FT               # [m]
B = B_FT * FT                     # [m]

# Positions in the Aircraft Reference System (x fwd, y right, z down), SPEC §3 [m]
R_CG_ARS = np.array([-(X_LE_MAC_FT + 0.2199 * CBAR_FT), -0.1416 / 12, -0.9761]) * FT   # 21.99 % MAC
R_REF_ARS = np.array([-(X_LE_MAC_FT + 0.25 * CBAR_FT), 0.0, -0.9401]) * FT            # 25 % MAC
