"""Aircraft models: generic rigid-body equations and the NASA GTM T2 (SPEC §1-§12)."""
