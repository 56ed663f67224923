<!-- A 3-link planar arm in the vertical plane under gravity, upright at qpos0 (every link pointing up):
     three limited hinges (±2.5 rad) about y, links of 0.3 m, motors of gear 10 in [-1, 1]. Held upright only
     by its motors: zero torque folds it down to its limits. -->
<mujoco model="arm3_gravity">
	<compiler angle="radian" inertiafromgeom="true"/>
	<default>
		<joint armature="0.05" damping="0.5" limited="true" range="-2.5 2.5" axis="0 1 0" type="hinge"/>
		<geom contype="0" conaffinity="0" type="capsule" size="0.03" density="1000" rgba="0.2 0.5 0.8 1"/>
		<motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="10.0"/>
	</default>
	<option gravity="0 0 -9.81" integrator="RK4" timestep="0.01"/>
	<worldbody>
		<geom name="base" type="cylinder" fromto="0 -0.05 0 0 0.05 0" size="0.05" rgba="0.5 0.5 0.5 1"/>
		<body name="link1" pos="0 0 0">
			<joint name="shoulder"/>
			<geom name="link1" fromto="0 0 0 0 0 0.3"/>
			<body name="link2" pos="0 0 0.3">
				<joint name="elbow"/>
				<geom name="link2" fromto="0 0 0 0 0 0.3"/>
				<body name="link3" pos="0 0 0.3">
					<joint name="wrist"/>
					<geom name="link3" fromto="0 0 0 0 0 0.3"/>
					<site name="tip" pos="0 0 0.3" size="0.01"/>
				</body>
			</body>
		</body>
	</worldbody>
	<actuator>
		<motor joint="shoulder"/>
		<motor joint="elbow"/>
		<motor joint="wrist"/>
	</actuator>
</mujoco>
