"""The NASA Generic Transport Model, tail T2 (SPEC §3-§12)."""
