"""sogt.errors: the user-facing error and warning, and check_at_least's one-line messages."""

import warnings

import pytest

from sogt.errors import SogtError, SogtWarning, check_at_least


def test_check_at_least_names_the_option_as_typed():
    with pytest.raises(SogtError) as err:
        check_at_least(n=(5, 1), images_per_scene=(0, 1), max_seconds=(-1.0, 0.5))
    # The first setting below its least, spelt as its command-line option.
    assert str(err.value) == "--images-per-scene must be at least 1, not 0"


def test_check_at_least_passes_the_least_value_and_none():
    check_at_least(n=(1, 1), spp=(None, 4), fraction=(0.25, 0.25))
    with pytest.raises(SogtError, match=r"^--fraction must be at least 0.25, not 0.2499$"):
        check_at_least(fraction=(0.2499, 0.25))


def test_the_error_and_warning_types():
    assert issubclass(SogtError, Exception) and not issubclass(SogtError, (ValueError, OSError))
    with pytest.warns(UserWarning, match="shown"):  # a plain warnings filter still sees it
        warnings.warn("shown", SogtWarning)
