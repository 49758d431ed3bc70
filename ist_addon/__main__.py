import faulthandler
import os
import sys

from .cli import main

# Crash reports (a fault inside a C extension) go to a duplicate of stderr: image reads
# briefly point fd 2 at /dev/null to mute libpng and OpenEXR (imageio._quiet_stderr),
# and a crash in that moment must still be reported to whoever runs the process.
_CRASH_LOG = os.fdopen(os.dup(2), "w")
faulthandler.enable(file=_CRASH_LOG)

sys.exit(main())
