"""Labelled arrays are filled by field name: a missed or unknown field is an error, never a
value under another field's label."""

import pytest

from acc_common.conversions import fill, labelled_array, labels


def test_values_land_under_their_own_labels_whatever_the_order():
    msg = fill(labelled_array(('gear', 'torque_applied_nm')), 5_000_000,
               {'torque_applied_nm': 120.0, 'gear': 2})
    assert labels(msg) == ['stamp_s', 'gear', 'torque_applied_nm']
    assert list(msg.data) == [0.005, 2.0, 120.0]


@pytest.mark.parametrize('values, message', [
    ({'gear': 2.0}, r"missing \['torque_applied_nm'\]"),
    ({'gear': 2.0, 'torque_applied_nm': 1.0, 'torque': 3.0}, r"unknown \['torque'\]"),
    ({'gear': 2.0, 'torque_nm': 1.0}, r"missing \['torque_applied_nm'\], unknown \['torque_nm'\]"),
    ((2.0,), '1 values for 2 fields'),
])
def test_a_missed_or_unknown_field_is_refused(values, message):
    with pytest.raises(ValueError, match=message):
        fill(labelled_array(('gear', 'torque_applied_nm')), 0, values)


def test_every_node_publishes_the_fields_acc_common_declares_for_its_topic():
    """The nodes take their labels from acc_common.fields (one declaration)."""
    from acc_common import topics
    from acc_common.fields import LABELLED_FIELDS
    from acc_outer.node import STATE_FIELDS as OUTER
    from adaptive_inner.node import STATE_FIELDS as INNER
    from rls_monitor.node import ESTIMATE_FIELDS
    from safety_supervisor.node import STATE_FIELDS as SUPERVISOR
    from acc_common.derived import DerivedMessages
    from vehicle_sim.node import STATE_FIELDS as VEHICLE, TRUTH_FIELDS
    status = tuple(labels(DerivedMessages().status)[1:])  # derived from the state
    assert LABELLED_FIELDS == {topics.OUTER_STATE: OUTER, topics.INNER_STATE: INNER,
                               topics.RLS_ESTIMATE: ESTIMATE_FIELDS,
                               topics.SUPERVISOR_STATE: SUPERVISOR, topics.TRUTH: TRUTH_FIELDS,
                               topics.VEHICLE_STATE: VEHICLE,
                               topics.POWERTRAIN_STATUS: status}
