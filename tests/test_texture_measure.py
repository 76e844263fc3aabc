"""The texture measure (``iglnav bench texture``): what a matcher can see per scene source."""
import numpy as np
import pytest

from iglnav_geo.pipelines import texture_measure as tm


def test_orb_inliers_count_matches_that_agree_and_nothing_on_a_bare_wall():
    rng = np.random.default_rng(0)
    img = (rng.random((240, 320, 3)) * 255).astype(np.uint8)
    import cv2

    img = cv2.GaussianBlur(img, (3, 3), 0)
    shifted = np.roll(img, 7, axis=1)
    assert tm.orb_inliers(img, shifted) > 100
    bare = np.full((240, 320, 3), 180, np.uint8)
    assert tm.orb_inliers(bare, bare) == 0
    assert tm.orb_keypoints(bare) == 0


@pytest.mark.slow
def test_apartment_goal_photos_carry_features_and_few_face_a_bare_wall():
    # photo-textured walls (own texture per face) and pictures along every wall: measured median 195 inliers and no
    # bare goal photo in 20 free-view goals of apartment-3 (7-Scenes frames 12 apart: 231); 8 goals here
    kp: list = []
    vals = tm.scene_pairs("builtin:apartment-3", n=8, seed=0, keypoints=kp)
    assert len(vals) == 8
    assert np.median(vals) >= 80
    assert np.mean(np.asarray(kp) < tm.BARE_KEYPOINTS) <= 0.15
