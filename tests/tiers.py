"""How hard the property tests try: 300 Hypothesis examples in CI (CI=true), a tenth locally.

`examples(n)` is the count for a test that runs `n` in CI; conftest.py loads the matching
Hypothesis profile for tests that set no count of their own.
"""

from __future__ import annotations

import os

CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")
LOCAL_SHARE = 0.1
CI_EXAMPLES = 300


def examples(in_ci: int) -> int:
    return in_ci if CI else max(10, round(in_ci * LOCAL_SHARE))
