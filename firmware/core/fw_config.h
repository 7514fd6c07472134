/*
 * Compile-time options of the portable firmware core. One header, so a
 * port can override any of them with -D on its compiler line.
 */
#ifndef FW_CONFIG_H
#define FW_CONFIG_H

/* FW_NJ, the device's joint count, and what follows from it: generated from the catalogue
 * (firmware_link/codegen.py; core/gen is the orthosis's, 2 joints) */
#include "gen/fw_joints.h"

/* The device's drives and extras (docs/protocol.md "Torque drives"), set by the generated header
 * of a device that has them; these defaults are the orthosis's class: every joint a PWM H-bridge
 * with a current sensor, no F/T sensor, no dead-man button. */
#ifndef FW_DRIVE_TORQUE_MASK
#define FW_DRIVE_TORQUE_MASK 0u
#endif
#ifndef FW_FT_SENSOR
#define FW_FT_SENSOR 0
#endif
#ifndef FW_DEADMAN
#define FW_DEADMAN 0
#endif
/* joint j (0-based) has a torque drive: a D/A torque reference and a servo-on line, no current
 * sensor, no H-bridge DIAG pin */
#define FW_DRIVE_TORQUE(j) (((FW_DRIVE_TORQUE_MASK >> (unsigned)(j)) & 1u) != 0u)
/* the D/A card's full scale (12 bits, offset binary) */
#define FW_DAC_MAX 4095u

#define FW_PROTOCOL_VERSION 2u
#define FW_VERSION_MAJOR 0u
#define FW_VERSION_MINOR 1u
#define FW_VERSION_PATCH 0u

#ifndef FW_MAX_WAYPOINTS
#define FW_MAX_WAYPOINTS 64u
#endif

/* Consecutive good SENSOR frames needed to leave a self-clearing safe state. */
#ifndef FW_RECOVER_FRAMES
#define FW_RECOVER_FRAMES 20u
#endif

/* Consecutive implausible samples before the implausible-reading reaction. */
#ifndef FW_IMPLAUSIBLE_DEBOUNCE
#define FW_IMPLAUSIBLE_DEBOUNCE 3u
#endif

/* SR-2: once |I| has exceeded the overcurrent limit, the overcurrent timer restarts only after
 * this long with every sample at or below it (dips shorter than this do not cool a winding). */
#ifndef FW_OVERCURRENT_RELEASE_MS
#define FW_OVERCURRENT_RELEASE_MS 20u
#endif

/*
 * In lockstep the link-silence watchdog counts simulated ticks (SENSOR and
 * CLOCK frames); the port's wall clock only guards against a rig that is
 * gone altogether, with this much larger timeout (see docs/protocol.md).
 */
#ifndef FW_LOCKSTEP_WALL_GUARD_MS
#define FW_LOCKSTEP_WALL_GUARD_MS 3000u
#endif

#define FW_ADC_MAX 4095u

#endif /* FW_CONFIG_H */
