"""
The lifecycle services of a lifecycle node, on deep request queues.

rcl_lifecycle creates a node's five lifecycle services with the default service
QoS (keep last 10): of a burst of 50 ``~/change_state`` requests only 10 were
answered, the rest were dropped from the full request queue before the
executor took them.  rclpy cannot give those services another QoS, so the node
is made with ``enable_communication_interface=False`` and
:func:`create_lifecycle_services` creates the same services (names, types,
rclpy's own handlers, the attributes rclpy keeps them in) with the QoS given.
``~/transition_event`` is not affected: rcl_lifecycle creates and publishes it
either way.
"""

from __future__ import annotations

from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
from rclpy.lifecycle import LifecycleNode
from rclpy.qos import QoSProfile

# Service name: type.  rclpy keeps each in ``_service_<name>`` and answers it with its
# ``LifecycleNodeMixin.__on_<name>`` (name-mangled).
SERVICES = {'change_state': ChangeState, 'get_state': GetState,
            'get_available_states': GetAvailableStates,
            'get_available_transitions': GetAvailableTransitions,
            'get_transition_graph': GetAvailableTransitions}


def create_lifecycle_services(node: LifecycleNode, qos: QoSProfile) -> None:
    """Give ``node``, made with ``enable_communication_interface=False``, its services."""
    if hasattr(node, '_service_change_state'):
        raise ValueError('the node has its lifecycle services: make it with '
                         'enable_communication_interface=False')
    for name, srv_type in SERVICES.items():
        handler = getattr(node, f'_LifecycleNodeMixin__on_{name}')
        service = node.create_service(srv_type, f'~/{name}', handler, qos_profile=qos)
        setattr(node, f'_service_{name}', service)
