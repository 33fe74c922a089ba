# Seated-user dimensions, metres. Source: the 2012 U.S. Army Anthropometric Survey (ANSUR II),
# Gordon C.C. et al., NATICK/TR-15/007 (2014), summary statistics by sex; values rounded to the
# nearest 5 mm as recalled from those tables (verify before clinical use; docs/SCENE.md lists
# which are derived rather than measured). Variable names follow ANSUR II.
sizes:
  p05_female:
    stature: 1.528
    acromialheight: 1.243
    sittingheight: 0.803
    eyeheightsitting: 0.690
    biacromialbreadth: 0.339
    chestbreadth: 0.255
    chestdepth: 0.212
    hipbreadthsitting: 0.357
    buttockkneelength: 0.546
    buttockpopliteallength: 0.447
    poplitealheight: 0.364
    shoulderelbowlength: 0.318
    radialestylionlength: 0.222
    elbowrestheight: 0.190
    thighclearance: 0.146
    handlength: 0.168
    handbreadth: 0.074
    headlength: 0.178
    headbreadth: 0.141
    tragiontopofhead: 0.117
    neckcircumference: 0.308
    calfcircumference: 0.320
    footlength: 0.229
    footbreadthhorizontal: 0.086
  p50_female:
    stature: 1.627
    acromialheight: 1.334
    sittingheight: 0.858
    eyeheightsitting: 0.741
    biacromialbreadth: 0.364
    chestbreadth: 0.280
    chestdepth: 0.240
    hipbreadthsitting: 0.400
    buttockkneelength: 0.589
    buttockpopliteallength: 0.485
    poplitealheight: 0.394
    shoulderelbowlength: 0.340
    radialestylionlength: 0.243
    elbowrestheight: 0.229
    thighclearance: 0.163
    handlength: 0.181
    handbreadth: 0.079
    headlength: 0.189
    headbreadth: 0.148
    tragiontopofhead: 0.127
    neckcircumference: 0.332
    calfcircumference: 0.355
    footlength: 0.246
    footbreadthhorizontal: 0.093
  p50_male:
    stature: 1.755
    acromialheight: 1.440
    sittingheight: 0.914
    eyeheightsitting: 0.793
    biacromialbreadth: 0.413
    chestbreadth: 0.325
    chestdepth: 0.255
    hipbreadthsitting: 0.387
    buttockkneelength: 0.616
    buttockpopliteallength: 0.500
    poplitealheight: 0.435
    shoulderelbowlength: 0.369
    radialestylionlength: 0.273
    elbowrestheight: 0.238
    thighclearance: 0.172
    handlength: 0.194
    handbreadth: 0.090
    headlength: 0.200
    headbreadth: 0.155
    tragiontopofhead: 0.131
    neckcircumference: 0.390
    calfcircumference: 0.385
    footlength: 0.271
    footbreadthhorizontal: 0.102
  p95_male:
    stature: 1.870
    acromialheight: 1.546
    sittingheight: 0.972
    eyeheightsitting: 0.848
    biacromialbreadth: 0.441
    chestbreadth: 0.360
    chestdepth: 0.295
    hipbreadthsitting: 0.430
    buttockkneelength: 0.662
    buttockpopliteallength: 0.540
    poplitealheight: 0.472
    shoulderelbowlength: 0.397
    radialestylionlength: 0.296
    elbowrestheight: 0.285
    thighclearance: 0.194
    handlength: 0.209
    handbreadth: 0.097
    headlength: 0.210
    headbreadth: 0.164
    tragiontopofhead: 0.142
    neckcircumference: 0.428
    calfcircumference: 0.420
    footlength: 0.290
    footbreadthhorizontal: 0.110
aliases:
  p05: p05_female
  p50: p50_male
  p95: p95_male
# Clearance margins per region (m): larger around the head and face than around furniture.
margins:
  head: 0.10
  face: 0.12
  neck: 0.08
  chest: 0.05
  arms: 0.04
  hands: 0.04
  lap: 0.04
  legs: 0.03
  feet: 0.03
