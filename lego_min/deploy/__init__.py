"""Chapter 7a: the policy on a robot. A websocket policy server in openpi's wire format (`lego-min serve`),
the robot-side loop (`lego-min deploy`) with a safety layer, and the robots it drives (the simulator, a
Franka through DROID).

    wire       the message format (msgpack + numpy arrays, openpi's) and the observation's fields
    server     PolicyServer: history, mask source and chunk schedule per episode
    client     PolicyClient: the robot's connection (openpi-client's WebsocketClientPolicy also works)
    safety     SafetyLayer: joint limits, velocity clamp, workspace box, binary gripper (the watchdog is in loop)
    kinematics the Panda's forward kinematics in numpy, for the workspace check
    robot      Robot, SimRobot, DroidRobot
    loop       deploy(): the control loop, pacing, watchdog, Ctrl-C, episode logs
"""
