import numpy as np
import pytest

from shared.masked import frame_median, row_median


@pytest.mark.parametrize("n", [7, 8])
def test_row_median_of_valid_entries_equals_numpy(rng, n):
    values = rng.normal(size=(20, n))
    valid = rng.random((20, n)) > 0.3
    valid[3] = False
    got = row_median(values, valid)
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanmedian(np.where(valid, values, np.nan), axis=1)
    np.testing.assert_allclose(got, want, equal_nan=True)


def test_frame_median_of_valid_points_equals_numpy(rng):
    x = rng.normal(size=(9, 5, 3))
    valid = rng.random((9, 5)) > 0.4
    valid[:, 2] = False
    got = frame_median(x, valid)
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanmedian(np.where(valid[..., None], x, np.nan), axis=0)
    np.testing.assert_allclose(got, want, equal_nan=True)
