"""InputError's one line: numpy's scalars are quoted as plain numbers."""

import numpy as np

from eventpose.errors import InputError


def test_a_value_of_numpy_scalars_is_quoted_as_plain_numbers():
    err = InputError("spans", path="gt.txt", value=(np.float64(0.0218), np.int64(3), [np.float32(0.5)]))
    assert str(err) == "gt.txt: spans ((0.0218, 3, [0.5]))"
    assert str(InputError("x", value=np.float64(1e-9))) == "x (1e-09)"
    assert str(InputError("x", value=np.array([1.5, 2.0]))) == "x ([1.5 2. ])"  # arrays keep numpy's str
