"""``python -m flm_tools.recorder``: the recorder node (:func:`flm_tools.recorder.node.main`)."""

import sys

from flm_tools.recorder.node import main

sys.exit(main())
