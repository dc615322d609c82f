/* servo-rt C core: the one header the C sources include.
 * The declarations live in the *_cdef.h files, which cffi also reads. */
#ifndef SERVO_RT_H
#define SERVO_RT_H

#include <stddef.h>
#include <stdint.h>

#include "types_cdef.h"
#include "cia402_cdef.h"
#include "segment_cdef.h"
#include "control_cdef.h"
#include "axis_cdef.h"
#include "plant_cdef.h"
#include "rtloop_cdef.h"
#include "sim_cdef.h"
#include "udpmc_cdef.h"
#include "canio_cdef.h"
#include "servo_cdef.h"
#include "dloop_cdef.h"
#include "drivecycle_cdef.h"

#endif
