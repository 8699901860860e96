"""A params file's numbers: the offline tools read them as rcl (the node's parser) reads them."""

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from riss_kfpci.io.params import read_parameter_mapping
from ros_helpers import unique_domain_id

pytestmark = pytest.mark.ros

SPELLINGS = ('1e-3', '1E3', '-2e+2', '5e-4', '1.0e-3', '.5', '5.', '+1.5', '3', '0x10', '.inf')


def rcl_values(path) -> dict:
    """The parameters as rcl parses the file for a node (what riss_kfpci_node gets)."""
    context = Context()
    rclpy.init(args=['probe', '--ros-args', '--params-file', str(path)], context=context,
               domain_id=unique_domain_id())
    try:
        node = Node('riss_kfpci_node', context=context,
                    automatically_declare_parameters_from_overrides=True)
        values = {p.name: p.value for p in node.get_parameters(
            [f'p{i}' for i in range(len(SPELLINGS))])}
        node.destroy_node()
        return values
    finally:
        context.try_shutdown()


def test_offline_numbers_equal_the_nodes(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('riss_kfpci_node:\n  ros__parameters:\n' + ''.join(
        f'    p{i}: {text}\n' for i, text in enumerate(SPELLINGS)))
    offline = read_parameter_mapping(path)
    node = rcl_values(path)
    assert offline == node
    assert {type(v) for v in offline.values()} == {float, int}
    assert offline['p0'] == 0.001
