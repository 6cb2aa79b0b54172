"""`rrt-ray report`: tables (`tables`) and figures (`plots`) from run and sweep folders."""
