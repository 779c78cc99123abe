"""``python -m console.recording.writer_main FD PATH``: the recorder's writer process.

:class:`~console.recording.writer.Recorder` starts it (console/recording/procwriter.py,
``spawn``) with the shared-memory ring's descriptor ``FD``; ``PATH`` (the file it writes) is
there for ``ps``.  It lives apart from both modules so that neither imports the other both
ways (tests/test_architecture.py).
"""

from __future__ import annotations

import sys

from console.recording import procwriter, writer

if __name__ == "__main__":
    sys.exit(procwriter.child_main(int(sys.argv[1]), writer))
