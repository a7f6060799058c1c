"""The hand-crafted texture floor: features that mean what they say."""

import numpy as np
import pytest

from vtl import preprocess as P


def _ribs(period: float, angle: float, size: int = 128) -> np.ndarray:
  yy, xx = np.mgrid[:size, :size].astype(np.float64)
  along = xx * np.cos(angle) + yy * np.sin(angle)
  return np.sin(2 * np.pi * along / period)


def _band(period: float, size: int = 128) -> int:
  edges = np.geomspace(2.0 / size, 0.5, P.TEXTURE_BANDS + 1)
  return int(np.digitize(1 / period, edges) - 1)


def test_texture_features_name_every_column():
  features = P.texture_features(np.zeros((3, 2, 32, 32)))
  assert features.shape == (3, 2, len(P.TEXTURE_FEATURES))
  assert np.isfinite(features).all()


@pytest.mark.parametrize("period", [4.0, 12.0])
def test_the_spectrum_peaks_in_the_band_of_the_relief_period(period):
  bands = P.texture_features(_ribs(period, 0.3))[:P.TEXTURE_BANDS]
  assert int(np.argmax(bands)) == _band(period)


def test_orientation_statistics_tell_ribs_from_a_lattice():
  ribs = P.texture_features(_ribs(8.0, 0.5))
  lattice = P.texture_features(_ribs(8.0, 0.5) + _ribs(8.0, 0.5 + np.pi / 2))
  noise = P.texture_features(
      np.random.default_rng(0).uniform(-1, 1, (128, 128)))
  coherence, fourfold = (P.TEXTURE_FEATURES.index(n)
                         for n in ("coherence", "fourfold"))
  assert ribs[coherence] > 0.95 and ribs[fourfold] > 0.9
  assert lattice[coherence] < 0.1 and lattice[fourfold] > 0.4
  assert noise[coherence] < 0.05 and noise[fourfold] < 0.1


def test_texture_features_do_not_depend_on_the_crop_rotation():
  # The crops are rotated at random: a feature that followed the angle would
  # be noise to the probe.
  straight = P.texture_features(_ribs(8.0, 0.0))
  turned = P.texture_features(_ribs(8.0, 0.9))
  strong = straight[:P.TEXTURE_BANDS] > straight[:P.TEXTURE_BANDS].max() - 3
  np.testing.assert_allclose(turned[:P.TEXTURE_BANDS][strong],
                             straight[:P.TEXTURE_BANDS][strong], atol=1.0)
  np.testing.assert_allclose(turned[P.TEXTURE_BANDS:],
                             straight[P.TEXTURE_BANDS:], atol=0.15)


def test_texture_features_refuse_what_is_not_a_square_crop():
  with pytest.raises(ValueError, match="square"):
    P.texture_features(np.zeros((4, 32, 16)))
  with pytest.raises(ValueError, match="NaN|finite"):
    P.texture_features(np.full((32, 32), np.nan))
