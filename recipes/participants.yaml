# Fixed participant lists (metres). `evaluation`: the 10 people of Table I and of the scenario
# checks, never used for training or tuning; `validation`: 10 others, for choosing models.
# Each list is a Latin hypercube over ANTHROPOMETRY_RANGES (envs/dressing/anthropometry.py):
# every length's range split into 10 strata, one participant per stratum (seeds 2026, 7).
# Collection draws its arms at random from the same ranges (recipes/collect.yaml).
evaluation:
  - {fist_radius: 0.0464, wrist_radius: 0.0368, forearm_radius: 0.0442, elbow_radius: 0.0514, upper_arm_radius: 0.0552, shoulder_radius: 0.066, forearm_length: 0.289, upper_arm_length: 0.322}
  - {fist_radius: 0.0432, wrist_radius: 0.034, forearm_radius: 0.0432, elbow_radius: 0.0498, upper_arm_radius: 0.052, shoulder_radius: 0.074, forearm_length: 0.283, upper_arm_length: 0.326}
  - {fist_radius: 0.0456, wrist_radius: 0.036, forearm_radius: 0.0447, elbow_radius: 0.0506, upper_arm_radius: 0.0576, shoulder_radius: 0.07, forearm_length: 0.295, upper_arm_length: 0.314}
  - {fist_radius: 0.0488, wrist_radius: 0.0356, forearm_radius: 0.0408, elbow_radius: 0.0494, upper_arm_radius: 0.0512, shoulder_radius: 0.076, forearm_length: 0.313, upper_arm_length: 0.33}
  - {fist_radius: 0.048, wrist_radius: 0.0364, forearm_radius: 0.0437, elbow_radius: 0.0482, upper_arm_radius: 0.0536, shoulder_radius: 0.082, forearm_length: 0.325, upper_arm_length: 0.306}
  - {fist_radius: 0.044, wrist_radius: 0.0336, forearm_radius: 0.0418, elbow_radius: 0.0502, upper_arm_radius: 0.0568, shoulder_radius: 0.08, forearm_length: 0.337, upper_arm_length: 0.338}
  - {fist_radius: 0.0424, wrist_radius: 0.0348, forearm_radius: 0.0427, elbow_radius: 0.051, upper_arm_radius: 0.0528, shoulder_radius: 0.084, forearm_length: 0.301, upper_arm_length: 0.31}
  - {fist_radius: 0.0448, wrist_radius: 0.0352, forearm_radius: 0.0423, elbow_radius: 0.0518, upper_arm_radius: 0.0504, shoulder_radius: 0.072, forearm_length: 0.319, upper_arm_length: 0.334}
  - {fist_radius: 0.0472, wrist_radius: 0.0332, forearm_radius: 0.0403, elbow_radius: 0.049, upper_arm_radius: 0.0544, shoulder_radius: 0.078, forearm_length: 0.307, upper_arm_length: 0.318}
  - {fist_radius: 0.0496, wrist_radius: 0.0344, forearm_radius: 0.0413, elbow_radius: 0.0486, upper_arm_radius: 0.056, shoulder_radius: 0.068, forearm_length: 0.331, upper_arm_length: 0.302}
validation:
  - {fist_radius: 0.0464, wrist_radius: 0.0336, forearm_radius: 0.0418, elbow_radius: 0.051, upper_arm_radius: 0.0552, shoulder_radius: 0.068, forearm_length: 0.283, upper_arm_length: 0.31}
  - {fist_radius: 0.0424, wrist_radius: 0.0364, forearm_radius: 0.0437, elbow_radius: 0.0482, upper_arm_radius: 0.0504, shoulder_radius: 0.082, forearm_length: 0.325, upper_arm_length: 0.326}
  - {fist_radius: 0.0448, wrist_radius: 0.0368, forearm_radius: 0.0432, elbow_radius: 0.0514, upper_arm_radius: 0.056, shoulder_radius: 0.066, forearm_length: 0.295, upper_arm_length: 0.306}
  - {fist_radius: 0.0456, wrist_radius: 0.0352, forearm_radius: 0.0413, elbow_radius: 0.0498, upper_arm_radius: 0.0512, shoulder_radius: 0.08, forearm_length: 0.331, upper_arm_length: 0.33}
  - {fist_radius: 0.0432, wrist_radius: 0.036, forearm_radius: 0.0447, elbow_radius: 0.049, upper_arm_radius: 0.0544, shoulder_radius: 0.07, forearm_length: 0.301, upper_arm_length: 0.338}
  - {fist_radius: 0.048, wrist_radius: 0.0348, forearm_radius: 0.0403, elbow_radius: 0.0506, upper_arm_radius: 0.0528, shoulder_radius: 0.084, forearm_length: 0.289, upper_arm_length: 0.314}
  - {fist_radius: 0.0496, wrist_radius: 0.0332, forearm_radius: 0.0427, elbow_radius: 0.0518, upper_arm_radius: 0.0536, shoulder_radius: 0.076, forearm_length: 0.307, upper_arm_length: 0.322}
  - {fist_radius: 0.0472, wrist_radius: 0.0344, forearm_radius: 0.0423, elbow_radius: 0.0494, upper_arm_radius: 0.0576, shoulder_radius: 0.078, forearm_length: 0.313, upper_arm_length: 0.318}
  - {fist_radius: 0.0488, wrist_radius: 0.0356, forearm_radius: 0.0408, elbow_radius: 0.0486, upper_arm_radius: 0.0568, shoulder_radius: 0.072, forearm_length: 0.337, upper_arm_length: 0.334}
  - {fist_radius: 0.044, wrist_radius: 0.034, forearm_radius: 0.0442, elbow_radius: 0.0502, upper_arm_radius: 0.052, shoulder_radius: 0.074, forearm_length: 0.319, upper_arm_length: 0.302}
