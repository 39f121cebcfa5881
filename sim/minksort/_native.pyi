"""Type stubs of the Rust extension module ``minksort._native``.

Sections per binding file (crates/minksort-py/src/*.rs); keep each inside its section.
"""

import numpy as np
import numpy.typing as npt
from typing import Any, Optional, Sequence

__version__: str

# ---- tracker (crates/minksort-py/src/tracker.rs) -------------------------------------------

# ---- eval (crates/minksort-py/src/eval.rs) ---------------------------------------------------

# ---- geom (crates/minksort-py/src/geom.rs) ---------------------------------------------------

# ---- net (crates/minksort-py/src/net.rs) -----------------------------------------------------
