"""Unit conversions, defined once (SPEC §1). Inside the project everything is SI and radians."""
import math

FT = 0.3048                    # m per ft (exact)
LBF = 4.4482216152605          # N per lbf
SLUG = 14.593902937206364      # kg per slug (lbf s^2 / ft)
SLUGFT2 = SLUG * FT**2         # kg m^2 per slug ft^2
PSF = LBF / FT**2              # Pa per lbf/ft^2
RANKINE = 5.0 / 9.0            # K per degree Rankine
KT = 1.0 / (0.592487 * 1 / FT)  # m/s per knot as the NASA model computes it: tas_kt = 0.592487 V_fps
DEG = math.pi / 180.0          # rad per degree
G0_FTPS2 = 32.17405            # gravity used by the NASA model [ft/s^2] (SPEC §9)
G0 = G0_FTPS2 * FT             # the same in SI [m/s^2] (= 9.80665)
