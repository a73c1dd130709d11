"""The plant-model seam's data object: shapes checked, the lumped model is eq 10 itself."""
from __future__ import annotations

import numpy as np
import pytest
from modal_models import oscillator_link_model

from flm_core.backend import ordered_matvec
from flm_core.link_model import LinkModel, lumped_link_model
from flm_core.model import FlexibleLinkParameters, state_space


def test_lumped_model_is_the_papers_state_space_with_identity_maps():
    params = FlexibleLinkParameters()
    model = lumped_link_model(params)
    amat, bvec = state_space(params)
    assert model.name == 'lumped' and model.n_states == 4
    np.testing.assert_array_equal(model.amat, amat)
    np.testing.assert_array_equal(model.bvec, bvec)
    np.testing.assert_array_equal(model.joint_map @ model.lift, np.eye(4))
    np.testing.assert_array_equal(model.gauge_row, [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(model.initial_state([0.1, 0.2, 0.3, 0.4]), [0.1, 0.2, 0.3, 0.4])


def test_matrices_are_read_only():
    model = lumped_link_model(FlexibleLinkParameters())
    with pytest.raises(ValueError, match='read-only'):
        model.amat[0, 0] = 1.0


@pytest.mark.parametrize('name, value, message', [
    ('bvec', np.zeros(5), r'LinkModel.bvec has shape \(5,\), expected \(4,\)'),
    ('joint_map', np.zeros((4, 3)), r'LinkModel.joint_map has shape \(4, 3\), expected \(4, 4\)'),
    ('gauge_row', [0.0, np.nan, 0.0, 0.0], 'LinkModel.gauge_row has a non-finite entry'),
], ids=['bvec', 'joint_map', 'gauge_nan'])
def test_a_wrong_matrix_is_refused_by_name(name, value, message):
    fields = dict(name='lumped', amat=np.zeros((4, 4)), bvec=np.zeros(4), disturbance_map=np.eye(4),
                  joint_map=np.eye(4), gauge_row=np.zeros(4), lift=np.eye(4))
    fields[name] = value
    with pytest.raises(ValueError, match=message):
        LinkModel(**fields)


def test_a_non_square_state_matrix_is_refused():
    with pytest.raises(ValueError, match=r'expected \(n, n\) with n >= 4'):
        LinkModel('beam', np.zeros((4, 5)), np.zeros(4), np.eye(4), np.eye(4), np.zeros(4), np.eye(4))


def test_the_lumped_state_is_its_joints_and_its_gauge_reads_alpha():
    model = lumped_link_model(FlexibleLinkParameters())
    assert model.states_are_joints and model.gauge_reads_alpha
    other = oscillator_link_model(FlexibleLinkParameters(), 1)
    assert not other.states_are_joints and not other.gauge_reads_alpha


def test_initial_state_lifts_the_joints_in_the_written_order():
    """x0 = lift @ joints, summed as a batch sums it (ordered_matvec), for a lift that mixes."""
    rng = np.random.default_rng(2)
    lift = rng.standard_normal((6, 4))
    model = LinkModel('beam', np.zeros((6, 6)), np.zeros(6), np.zeros((6, 4)), np.zeros((4, 6)),
                      np.zeros(6), lift)
    joints = [0.1, -0.2, 0.3, 0.05]
    x0 = model.initial_state(joints)
    np.testing.assert_array_equal(x0, ordered_matvec(lift, np.array(joints)))
    np.testing.assert_array_equal(x0, ordered_matvec(lift[:, :, None], np.array(joints)[:, None])[:, 0])
    np.testing.assert_allclose(x0, lift @ joints, rtol=1e-14, atol=1e-16)
