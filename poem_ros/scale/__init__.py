"""Running many fits, and big EM, on Ray (the optional extra poem_ros[scale]) or serially here."""
