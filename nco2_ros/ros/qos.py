"""The QoS profiles of the planner's topics and service, shared by its publishers and peers."""

from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Transient-local so a latched publisher's last MarkerArray arrives; depth for incremental ones.
SITES_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Reliable: every energy update triggers a replan and must not be lost.
BUDGET_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Battery drivers publish a sensor stream; best effort accepts reliable publishers too.
BATTERY_QOS = qos_profile_sensor_data
DEPOT_QOS = LATCHED  # latched state: a late-starting planner still gets the depot
STATUS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
POSE_QOS = qos_profile_sensor_data
# Requests queue here until the executor takes them: the default depth of 10 dropped most of
# a burst of asynchronous calls (10 answers to 200).
SERVICE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
