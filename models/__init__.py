"""Aircraft models: generic rigid-body equations and the NASA GTM T2 (SPEC §1-§12)."""
from models.blas import single_thread as _single_thread

_single_thread()        # before any solve: one BLAS thread per process (models.blas)
