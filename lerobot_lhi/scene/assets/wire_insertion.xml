<!--
  Wire insertion into a screw-terminal hole (paper §4.1, Fig. 12), for MuJoCo >= 4.0.
  SI units. World origin = hole centre on the face plate's mid-plane; +x = insertion direction; z up.
  Randomised at reset by lerobot_lhi/scene/world.py without recompiling: block yaw about its pivot and placement
  (body_quat / body_pos of "block"), the wire's grasp offset, reach and tilt (body_pos / body_quat of "wire_root"),
  its pre-bend and imperfection (a static tip load), gripper start (mocap_pos), lights, material tints, clutter;
  and, when a perturbation factor asks (scene/perturbations.py), the rig's pose, textures and distractors.
  The stereo rig's pose and intrinsics are set by scene/cameras.py from the geometry (see there).
-->
<mujoco model="wire_insertion">
  <compiler angle="radian" autolimits="true"/>
  <!-- Flex rod bending needs the discrete integrator and Newton; pyramidal cone + friction 0.3 keep
       flex contact stiff (an elliptic cone or friction >= 0.6 measured 3-4x softer). Gravity off: a real
       0.8 mm copper wire's sag is negligible. -->
  <option timestep="0.001" integrator="discrete" solver="Newton" cone="pyramidal" gravity="0 0 0"
          iterations="50" tolerance="1e-8"/>
  <visual>
    <!-- shadowsize=0 offsamples=0: default quality costs ~60 ms/frame on llvmpipe, this ~1.5 ms. -->
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="512" offheight="512"/>
    <headlight ambient="0.1 0.1 0.1" diffuse="0.2 0.2 0.2" specular="0 0 0"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <!-- the millimetre scene: frames the MuJoCo viewer on the hole and sizes directional-light shadow maps -->
  <statistic center="-0.012 0 -0.004" extent="0.05"/>

  <!-- Builtin procedural textures: nothing to download. World.py varies tints per episode. -->
  <asset>
    <texture name="bench" type="2d" builtin="flat" width="256" height="256" rgb1="0.22 0.24 0.26" mark="random"
             random="0.12" markrgb="0.36 0.38 0.40"/>
    <material name="bench" texture="bench" texrepeat="6 6" specular="0.25" shininess="0.2"/>
    <texture name="plastic" type="2d" builtin="flat" width="64" height="64" rgb1="0.16 0.45 0.30" mark="random"
             random="0.05" markrgb="0.24 0.56 0.38"/>
    <material name="plastic" texture="plastic" texrepeat="3 3" specular="0.35" shininess="0.35"/>
    <!-- a bare copper wire: strongly specular, so it glints under a bright key light -->
    <material name="copper" rgba="0.80 0.47 0.25 1" specular="0.9" shininess="0.85"/>
    <material name="steel" rgba="0.72 0.72 0.70 1" specular="0.8" shininess="0.7"/>
    <material name="part_dark" rgba="0.08 0.08 0.09 1" specular="0.3" shininess="0.5"/>
    <material name="part_blue" rgba="0.20 0.35 0.70 1" specular="0.3" shininess="0.5"/>
    <material name="part_beige" rgba="0.78 0.70 0.52 1" specular="0.2" shininess="0.3"/>
  </asset>

  <default>
    <default class="solid">
      <geom type="box" material="plastic" contype="1" conaffinity="1" friction="0.3"
            solref="0.002 1" solimp="0.95 0.99 0.001" condim="3" group="0"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
  </default>

  <worldbody>
    <light name="key" mode="fixed" directional="true" pos="-0.1 -0.1 0.3" dir="0.7 0.5 -0.7" castshadow="false"
           diffuse="0.7 0.7 0.7" specular="0.2 0.2 0.2" ambient="0.15 0.15 0.15"/>
    <light name="fill" mode="fixed" directional="true" pos="0.1 0.1 0.3" dir="-0.4 0.2 -0.6" castshadow="false"
           diffuse="0 0 0" specular="0 0 0" ambient="0 0 0"/>
    <light name="spot" mode="fixed" pos="-0.08 -0.12 0.12" dir="0.5 0.8 -0.8" cutoff="25" exponent="8"
           attenuation="1 2 20" castshadow="false" diffuse="0 0 0" specular="0 0 0" ambient="0 0 0"/>

    <!-- PCB/table: 12 mm below the hole, below every reachable wire-tip height (start |z| <= 8 mm). -->
    <geom name="table" class="solid" type="plane" size="0.15 0.15 0.01" pos="0 0 -0.012" material="bench"/>

    <!-- Screw-terminal block, built from boxes (a mesh would collide as its convex hull and lose the hole).
         Block frame: origin at the hole centre on the plate mid-plane, x into the hole. world.py turns it by theta
         about a vertical axis PIVOT_X behind the hole (the block's mounting post) and shifts it on the board, so the
         hole itself moves; the world origin is the hole centre at theta = 0 without offset.
         Face plate: 1.0 mm thick (x in [-0.5, 0.5] mm), outline y in [-5.2, 5.2], z up to 4.5 mm, octagonal hole 1.8 mm
         across flats (4 slabs around a 1.8 mm square + 4 corner chamfers rotated 45 deg about x).
         Chamber behind it: x in [0.5, 9.8] mm, y in [-4.5, 1.4] mm, z in [-1.4, 1.4] mm; deep enough for the stroke
         to p_end at every reach / hole depth, asymmetric towards -y because at yaw theta the wire (moving along world
         +x) drifts to -y in the block frame by tan(theta) per mm.
         The lower part (z down to the table) closes the face below: a wire cannot pass under the block. -->
    <body name="block" pos="0 0 0">
      <geom name="plate_top" class="solid" material="plastic" pos="0 0 0.0027" size="0.0005 0.0052 0.0018"/>
      <geom name="plate_bottom" class="solid" material="plastic" pos="0 0 -0.0027" size="0.0005 0.0052 0.0018"/>
      <geom name="plate_left" class="solid" material="plastic" pos="0 -0.00305 0" size="0.0005 0.00215 0.00095"/>
      <geom name="plate_right" class="solid" material="plastic" pos="0 0.00305 0" size="0.0005 0.00215 0.00095"/>
      <!-- chamfers: inner face at 0.9 mm from the centre along the diagonal (radial half 0.4, centre 1.3 mm);
           recessed 5 um in x so their front face does not z-fight the slabs' -->
      <geom name="chamfer_pp" class="solid" material="plastic" pos="0.000005 0.000919 0.000919" size="0.000495 0.0004 0.00038" euler="0.785398 0 0"/>
      <geom name="chamfer_mm" class="solid" material="plastic" pos="0.000005 -0.000919 -0.000919" size="0.000495 0.0004 0.00038" euler="0.785398 0 0"/>
      <geom name="chamfer_pm" class="solid" material="plastic" pos="0.000005 0.000919 -0.000919" size="0.000495 0.00038 0.0004" euler="0.785398 0 0"/>
      <geom name="chamfer_mp" class="solid" material="plastic" pos="0.000005 -0.000919 0.000919" size="0.000495 0.00038 0.0004" euler="0.785398 0 0"/>
      <!-- chamber walls (start 50 um inside the plate to hide seams) and back wall -->
      <geom name="chamber_top" class="solid" material="plastic" pos="0.005625 0 0.00295" size="0.005175 0.0052 0.00155"/>
      <geom name="chamber_bottom" class="solid" material="plastic" pos="0.005625 0 -0.00295" size="0.005175 0.0052 0.00155"/>
      <geom name="chamber_left" class="solid" material="plastic" pos="0.005625 -0.00485 0" size="0.005175 0.00035 0.00145"/>
      <geom name="chamber_right" class="solid" material="plastic" pos="0.005625 0.0033 0" size="0.005175 0.0019 0.00145"/>
      <geom name="chamber_back" class="solid" material="plastic" pos="0.0103 -0.00155 0" size="0.0005 0.00295 0.00145"/>
      <geom name="base" class="solid" material="plastic" pos="0.00515 0 -0.00825" size="0.00565 0.0052 0.00375"/>
      <!-- screw head on top (the clamp of a screw terminal), with a visual slot -->
      <geom name="screw_head" class="solid" type="cylinder" material="steel" pos="0.0050 0 0.0051" size="0.0025 0.0006"/>
      <geom name="screw_slot" class="visual" type="box" pos="0.0050 0 0.00572" size="0.0023 0.00035 0.0001" rgba="0.2 0.2 0.2 1"/>
      <!-- visual-only dark liner filling the chamber: the hole reads as a dark opening (it hides the wire inside) -->
      <geom name="hole_liner" class="visual" type="box" pos="0.00515 -0.00155 0" size="0.0046 0.0029 0.0014" rgba="0.02 0.02 0.02 1"/>
    </body>

    <!-- Bench clutter (other components, solder offcuts): visual only, low (<= 1.5 mm), placed by world.py per episode
         in the room condition and parked under the table otherwise. -->
    <geom name="clutter0" class="visual" type="box" material="part_dark" pos="0 0 -0.05" size="0.003 0.0015 0.0007"/>
    <geom name="clutter1" class="visual" type="box" material="part_blue" pos="0 0 -0.05" size="0.0025 0.0012 0.0006"/>
    <geom name="clutter2" class="visual" type="cylinder" material="part_beige" pos="0 0 -0.05" size="0.0012 0.003" euler="0 1.5708 0"/>
    <geom name="clutter3" class="visual" type="capsule" material="copper" pos="0 0 -0.05" size="0.0004 0.006" euler="1.5708 0 0.7"/>
    <geom name="clutter4" class="visual" type="box" material="part_dark" pos="0 0 -0.05" size="0.002 0.002 0.0008"/>
    <geom name="clutter5" class="visual" type="cylinder" material="steel" pos="0 0 -0.05" size="0.0015 0.0004"/>

    <!-- Distractors (scene/perturbations.py, factor "distractors"): low parts a lab bench collects, visual only,
         placed by world.py when the factor asks for them and parked under the table otherwise; in the order the
         levels add them: an IC, a nut, a resistor, a terminal-block offcut, two offcuts of the copper wire. -->
    <geom name="distractor0" class="visual" type="box" material="part_dark" pos="0 0 -0.05" size="0.0025 0.0015 0.0006"/>
    <geom name="distractor1" class="visual" type="cylinder" material="steel" pos="0 0 -0.05" size="0.0016 0.0006"/>
    <geom name="distractor2" class="visual" type="cylinder" material="part_beige" pos="0 0 -0.05" size="0.0008 0.0028" euler="0 1.5708 0"/>
    <geom name="distractor3" class="visual" type="box" material="plastic" pos="0 0 -0.05" size="0.003 0.002 0.0012"/>
    <geom name="distractor4" class="visual" type="capsule" material="copper" pos="0 0 -0.05" size="0.0004 0.006" euler="1.5708 0 0"/>
    <geom name="distractor5" class="visual" type="capsule" material="copper" pos="0 0 -0.05" size="0.0004 0.004" euler="0 1.5708 0"/>

    <!-- Gripper = robot tip (the xArm6 TCP): a mocap body moved by the integrated velocity command. -->
    <body name="gripper" mocap="true" pos="-0.0505 0 0">
      <geom name="finger_l" class="visual" type="box" pos="0.00175 0 0.0016" size="0.0025 0.003 0.0012" rgba="0.55 0.55 0.58 1"/>
      <geom name="finger_r" class="visual" type="box" pos="0.00175 0 -0.0016" size="0.0025 0.003 0.0012" rgba="0.55 0.55 0.58 1"/>
      <geom name="wrist" class="visual" type="box" pos="-0.012 0 0.004" size="0.010 0.006 0.006" rgba="0.85 0.85 0.87 1"/>
      <!-- grasp offset of the wire relative to the fingers (paper Fig. 12: tip within [-5, 5] mm in y and z) -->
      <body name="wire_root" pos="0 0 0">
        <!-- 0.8 mm wire, 11 edges x 3.5 mm; the first edge (vertices 0, 1) is pinned in the grasp, 10 free (35 mm).
             Young 3e10, mass 1 g, edge equality solref 1e-5: straight in free space, buckles at ~10 N when the tip sticks.
             damping must be 0 for an elastic flex pinned to a mocap body. -->
        <flexcomp name="wire" type="grid" dim="1" count="12 1 1" spacing="0.0035 1 1" pos="0.01925 0 0"
                  radius="0.0004" mass="0.001" material="copper" group="2">
          <elasticity young="3e10" poisson="0.3" damping="0"/>
          <edge equality="true" solref="1e-5 1"/>
          <contact solref="0.002 1" solimp="0.95 0.99 0.001" friction="0.3" condim="3" selfcollide="none"
                   contype="1" conaffinity="1"/>
          <pin id="0 1"/>
        </flexcomp>
      </body>
    </body>

    <!-- stereo rig (ZED mini, 63 mm baseline): pose and intrinsics are set by scene/cameras.py -->
    <camera name="left" mode="fixed" pos="-0.12 -0.15 0.13" sensorsize="0.00128 0.00128" focal="0.00704 0.00704" resolution="128 128"/>
    <camera name="right" mode="fixed" pos="-0.10 -0.15 0.13" sensorsize="0.00128 0.00128" focal="0.00704 0.00704" resolution="128 128"/>
  </worldbody>
</mujoco>
