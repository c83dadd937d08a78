"""exo_ros: master-slave control suite for a 2-DOF lower-limb rehabilitation exoskeleton."""
