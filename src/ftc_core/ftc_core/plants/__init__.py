"""Plants stepped in Python outside the compiled loop (the MuJoCo robot), and their loop."""
