# Wheelchair + seated user (50th percentile, ANSUR II male), no environment.
name: default
description: Permobil M3 Corpus class wheelchair with the seated user; arm on the right-front mount.
adl: []
wheelchair: {}
user: {size: p50}
bodies: []
allowed_collisions: []
