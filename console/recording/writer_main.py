"""``python -m console.recording.writer_main FD PATH``: the recorder's writer process.

:class:`~console.recording.writer.Recorder` starts it (console/recording/procwriter.py,
``spawn``) with the shared-memory ring's descriptor ``FD``; ``PATH`` (the file it writes) is
there for ``ps``.  It lives apart from both modules so that neither imports the other both
ways (tests/test_architecture.py).
"""

from __future__ import annotations

import os
import sys

from console.recording import procwriter, writer

if __name__ == "__main__":
    code = procwriter.child_main(int(sys.argv[1]), writer)
    # the file is finished and closed and the ring's header says so: no interpreter teardown
    # (numpy's and the others' finalisers, ~20-50 ms) for the parent's close() to wait for
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
