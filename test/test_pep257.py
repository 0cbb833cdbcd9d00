"""The ament pep257 docstring lint."""

from ament_pep257.main import main
import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    # The ament convention, less D213/D413: numpydoc docstrings (STYLE.md) put the summary on
    # the first line and need no blank line after their last section. '.' holds test/ too
    # (naming test as well checked each of its files twice).
    rc = main(argv=['--add-ignore', 'D213', 'D413', '--', '.'])
    assert rc == 0, 'Found code style errors / warnings'
