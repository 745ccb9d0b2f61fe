"""python -m crank"""

import sys

from .cli import main

sys.exit(main())
