"""The series of a recording (acc_recordings.series) and of the offline loop (closed_loop.SERIES)
name the same quantity the same way, and the monitor reads only declared fields."""

import pytest

from acc_studies.closed_loop import SERIES
from acc_recordings.series import _checked
from acc_recordings.series import SERIES_SPEC
from acc_common import topics

#: What only the graph's messages carry (the offline loop has no such series).
GRAPH_ONLY = {'covariance_condition', 'inner_projected', 'inner_saturated', 'inner_valid',
              'relative_speed', 'rls_updated', 'torque_applied',
              'theta_0', 'theta_1', 'theta_2', 'theta_3', 'theta_4'}  # the offline 'theta'
#: What only the offline loop keeps (positions; the graph's 't' and 'theta' are assembled).
OFFLINE_ONLY = {'t', 'theta', 'x_ego', 'x_lead'}


def test_the_graph_and_the_offline_loop_name_their_series_alike():
    graph = {name for fields in SERIES_SPEC.values() for name in fields}
    assert graph - set(SERIES) == GRAPH_ONLY
    assert set(SERIES) - graph == OFFLINE_ONLY


def test_a_series_of_an_undeclared_field_is_refused_at_import():
    with pytest.raises(ValueError, match='torque_nn'):
        _checked({topics.SUPERVISOR_STATE: {'torque_cmd': 'torque_nn'}})
