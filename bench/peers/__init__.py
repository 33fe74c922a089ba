"""Side-by-side benchmark against mplib and pyroboplan (issue 9). See bench/peers/README.md."""
