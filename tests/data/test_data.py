import numpy as np
import torch

from eventpose.data.datasets import EventWindowDataset, PoseNormalizer, resize_nearest
from eventpose.data.representations import polarity_image
from eventpose.data.windows import windows_between_stamps


def test_normalizer_round_trip_and_train_only_statistics():
    poses = np.array([[0.0, 1, 2, 0, 0, 0, 1], [2.0, 1, 4, 0, 0, 0, 1]])
    norm = PoseNormalizer.fit(poses)
    assert norm.position_mean == (1.0, 1.0, 3.0) and norm.position_std == (1.0, 1.0, 1.0)
    np.testing.assert_allclose(norm.denormalize(norm.normalize(poses)), poses)
    assert PoseNormalizer.from_dict(norm.to_dict()) == norm


def test_dataset_yields_images_and_labels(tiny_sequence):
    seq = tiny_sequence
    w = windows_between_stamps(seq.events.t, seq.poses.t)
    ds = EventWindowDataset(seq, w, np.array([0, 5, 7]))
    x, y = ds[1]
    assert x.shape == (1, seq.height, seq.width) and x.dtype == torch.float32
    np.testing.assert_array_equal(x[0].numpy(), polarity_image(seq.events, w.take([5]), seq.shape)[0])
    np.testing.assert_allclose(y.numpy(), seq.poses.as_array()[w.label_index[5]], rtol=1e-6)
    batch = torch.utils.data.DataLoader(ds, batch_size=3)
    xb, yb = next(iter(batch))
    assert xb.shape == (3, 1, seq.height, seq.width) and yb.shape == (3, 7)


def test_dataset_resize_channels_and_other_representations(tiny_sequence):
    seq = tiny_sequence
    w = windows_between_stamps(seq.events.t, seq.poses.t)
    ds = EventWindowDataset(seq, w, input_size=(32, 32), channels=3)
    x, _ = ds[0]
    assert x.shape == (3, 32, 32)
    assert set(np.unique(x.numpy())) <= {0.0, 0.5, 1.0}
    vox = EventWindowDataset(seq, w, representation="voxel", representation_options={"num_bins": 4}, fraction=0.5)
    assert vox[2][0].shape == (4, seq.height, seq.width)


def test_resize_nearest_keeps_values():
    img = torch.tensor([[[[0.0, 0.5], [1.0, 0.5]]]])
    out = resize_nearest(img, (4, 4))
    assert out.shape == (1, 1, 4, 4) and set(out.unique().tolist()) == {0.0, 0.5, 1.0}
