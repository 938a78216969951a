import numpy as np
import pytest

from shared.masked import row_median


@pytest.mark.parametrize("n", [7, 8])
def test_row_median_of_valid_entries_equals_numpy(rng, n):
    values = rng.normal(size=(20, n))
    valid = rng.random((20, n)) > 0.3
    valid[3] = False
    got = row_median(values, valid)
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanmedian(np.where(valid, values, np.nan), axis=1)
    np.testing.assert_allclose(got, want, equal_nan=True)
