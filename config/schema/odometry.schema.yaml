$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.odometry
description: Dead reckoning from the wheel encoders (stages/odometry.py); the platform's geometry is the site's `robot` section.
type: object
additionalProperties: false
properties:
  use_imu: {type: boolean, default: true, description: "Take the heading from the IMU's yaw rate where the day has an IMU log (wheels alone are always reported beside it)."}
