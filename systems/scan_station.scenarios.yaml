# drake-us scan station variants. Load one with
#   drake-us sim --scenario-file systems/scan_station.scenarios.yaml --scenario-name Sim
# Relative paths (calibration files, models) are taken from this file's folder.
# `Sim*` variants simulate the iiwa, camera and patient; `Hardware*` variants talk to the real
# iiwa through Drake's iiwa LCM driver messages (IIWA_COMMAND / IIWA_STATUS) and read the camera
# from its LCM image channel. The `*Scan` variants run the iiwa in torque mode for the hybrid
# impedance controller (the driver compensates gravity, as the real iiwa in torque mode does).

_common: &common
  iiwa_model: package://drake_us/iiwa14/iiwa14.urdf
  # Probe pointing down 0.55 m above the table, 0.28 m in front of the base: out of the
  # camera's view of the patient, who lies 0.6 m in front of the base.
  home_position_rad: [0.0, -0.29, 0.0, -1.83, 0.0, 1.59, 0.0]
  probe:
    model: package://drake_us/probe/linear_probe.sdf
    tip_frame: probe_tip
    mount_calibration: calibration/X_FP.yaml
    image_calibration: calibration/X_PI.yaml
  table_model: package://drake_us/scene/table.sdf
  X_WT:
    translation: [0.45, 0.0, 0.0]
  patient:
    model: package://drake_us/scene/placeholder_arm.sdf
    # The arm lies across the robot's front along +y, shoulder at y = -0.32 m.
    X_WA:
      translation: [0.6, -0.32, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, 90.0] }
  camera:
    calibration: calibration/X_BC.yaml
    lcm_channel: DRAKE_RGBD_CAMERA_IMAGES
    # Azure Kinect NFOV unbinned-like: 640 x 576 depth, colour aligned to depth, 30 fps.
    config:
      name: camera
      width: 640
      height: 576
      focal: !FocalLength { x: 504.0, y: 504.0 }
      center_x: 320.0
      center_y: 288.0
      clipping_near: 0.1
      clipping_far: 5.0
      z_near: 0.25
      z_far: 3.86
      fps: 30.0
      rgb: true
      depth: true
      label: true
      renderer_name: drake_us_vtk
  # Everything but the driver's external-torque filter is discrete (1 kHz plant and control):
  # one explicit Euler step per millisecond integrates that filter (time constant 10 ms)
  # accurately at a fraction of the cost of the default error-controlled RK3.
  simulator_config:
    integration_scheme: explicit_euler
    max_step_size: 0.001
    use_error_control: false
  plant_config:
    time_step: 0.001
    contact_model: hydroelastic_with_fallback
    discrete_contact_approximation: similar
  lcm_buses:
    default:
      lcm_url: "udpm://239.241.129.92:20185?ttl=0"

_position_driver: &position_driver
  control_mode: position_and_torque
  hand_model_name: probe
  lcm_bus: default
  lcm_status_period: 0.005

# Torque commands every millisecond (the iiwa's FRI cycle): the scan's impedance controller
# closes its loop through these messages, and at 200 Hz the delay makes the wrist oscillate.
_torque_driver: &torque_driver
  control_mode: torque_only
  hand_model_name: probe
  lcm_bus: default
  lcm_status_period: 0.001

Sim:
  <<: *common
  hardware: false
  iiwa_driver: *position_driver

SimScan:
  <<: *common
  hardware: false
  iiwa_driver: *torque_driver

Hardware:
  <<: *common
  hardware: true
  iiwa_driver: *position_driver

HardwareScan:
  <<: *common
  hardware: true
  iiwa_driver: *torque_driver
