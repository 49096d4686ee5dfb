"""The one check every "this BVH is refused" table in the tests makes of its rows."""

import pytest

from mocapfit.errors import InputError
from mocapfit.formats.bvh import read_bvh


def assert_refused_at(path, data, line, text):
    """``data`` written to ``path`` is refused by read_bvh with a one-line message that
    starts "path:line: " (where the CLI user looks first) and holds ``text``."""
    path.write_bytes(data)
    with pytest.raises(InputError) as info:
        read_bvh(path)
    msg = str(info.value)
    # Plain asserts outside a test module are not rewritten by pytest: name the message.
    assert msg.startswith(f"{path}:{line}: "), msg
    assert text in msg, msg
    assert len(msg.splitlines()) == 1, msg
