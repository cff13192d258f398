import sys
from pathlib import Path

from rpnn.process import use_kernel_cache_of_these_sources

sys.path.insert(0, str(Path(__file__).parent))
use_kernel_cache_of_these_sources()  # as the CLI does, before any test imports kernels
