"""The repository's own rules that a checkout on another machine depends on."""

from __future__ import annotations

import re

from _helpers import REPO_ROOT


def test_data_tests_use_the_one_data_root_helper():
    """Public test data is found through ``_helpers.data_root``/``data_file`` (the folder
    ``../shared/data`` beside the repository), never by a machine path or a path a test
    module builds itself, so every data test runs in any checkout layout, CI's clone too."""
    bad = []
    for f in sorted((REPO_ROOT / "tests").glob("*.py")):
        if f.name == "_helpers.py":
            continue
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if re.search(r"[\"']/(work|home|root|Users|tmp)/[^\"']*shared", line) \
                    or re.search(r"[\"']shared[\"']\s*/\s*[\"']data[\"']", line):
                bad.append(f"{f.name}:{i}: {line.strip()}")
    assert not bad, bad
