"""
Keep a lifecycle node alive through invalid lifecycle requests and unanswerable services.

rclpy raises out of the executor for a transition the state machine does not
have (``activate`` while active, id 99, ...) and for a response whose client has
gone; a stack that retries transitions would lose its node.  These wrappers turn
both into a logged refusal; they patch rclpy's own services of the node
(``_service_change_state`` and ``_services``, as rclpy names them).
"""

from __future__ import annotations

from typing import Callable

from rclpy.lifecycle import LifecycleNode


def guard_lifecycle_services(node: LifecycleNode, warn: Callable[[str], None]) -> None:
    """
    Make an invalid lifecycle request a refusal instead of the end of the process.

    ``warn`` logs a response that cannot be sent (see :func:`guard_responses`).
    """
    service = node._service_change_state
    change_state = service.callback

    def refuse_invalid(request, response):
        try:
            return change_state(request, response)
        except Exception as error:  # rclpy's RCLError: no such transition from here
            transition = request.transition
            node.get_logger().warning(
                f'lifecycle transition refused (id {transition.id}, label '
                f'{transition.label!r}) in state {node._state_machine.current_state[1]!r}:'
                f' {error}')
            response.success = False
            return response

    service.callback = refuse_invalid
    for lifecycle_service in node._services:
        guard_responses(lifecycle_service, warn)


def guard_responses(service, warn: Callable[[str], None]) -> None:
    """Log with ``warn``, instead of raising, when a service's response cannot be sent."""
    send = service.send_response

    def send_or_warn(response, header) -> None:
        try:
            send(response, header)
        except Exception as error:  # the requester is gone: nothing to answer
            warn(f'{service.srv_name}: response not sent: {error}')

    service.send_response = send_or_warn
