"""The exit codes of every `swarm` verb and process: a contract scripts and CI rely on."""

EXIT_OK = 0  # converged, safe, or done
EXIT_ERROR = 1  # bad input or a failure; one `error: ...` line on stderr
EXIT_NOT_CONVERGED = 3  # ran, but the formation did not converge
EXIT_UNSAFE = EXIT_NOT_CONVERGED  # `swarm certify`: some triangle is not safe at this gain
