/* servo-rt C core: the CiA 402 (IEC 61800-7-201) constants and the master's controlword walk,
 * the one set for the whole project (servo_rt.cia402.statemachine reads them from here).
 * cffi cdef header: plain declarations only (see build_core.py). */

/* Controlword bits */
#define SRT_CW_SWITCH_ON         0x0001
#define SRT_CW_ENABLE_VOLTAGE    0x0002
#define SRT_CW_QUICK_STOP        0x0004   /* active low */
#define SRT_CW_ENABLE_OPERATION  0x0008
#define SRT_CW_FAULT_RESET       0x0080
#define SRT_CW_HALT              0x0100
/* Controlword values of the device-control commands (CiA 402-2 table 5) */
#define SRT_CWV_SHUTDOWN         0x0006
#define SRT_CWV_SWITCH_ON        0x0007
#define SRT_CWV_ENABLE_OPERATION 0x000F
#define SRT_CWV_DISABLE_VOLTAGE  0x0000
#define SRT_CWV_QUICK_STOP       0x0002
#define SRT_CWV_FAULT_RESET      0x0080

/* Statusword bits */
#define SRT_SW_READY_TO_SWITCH_ON  0x0001
#define SRT_SW_SWITCHED_ON         0x0002
#define SRT_SW_OPERATION_ENABLED   0x0004
#define SRT_SW_FAULT               0x0008
#define SRT_SW_VOLTAGE_ENABLED     0x0010
#define SRT_SW_QUICK_STOP          0x0020   /* active low */
#define SRT_SW_SWITCH_ON_DISABLED  0x0040
#define SRT_SW_WARNING             0x0080
#define SRT_SW_REMOTE              0x0200
#define SRT_SW_TARGET_REACHED      0x0400
#define SRT_SW_INTERNAL_LIMIT      0x0800
#define SRT_SW_FOLLOWS_COMMAND     0x1000

/* Power drive system states (statusword patterns of CiA 402-2 table 30) */
#define SRT_DS_UNKNOWN              0   /* a pattern CiA 402 does not define */
#define SRT_DS_NOT_READY            1
#define SRT_DS_SWITCH_ON_DISABLED   2
#define SRT_DS_READY_TO_SWITCH_ON   3
#define SRT_DS_SWITCHED_ON          4
#define SRT_DS_OPERATION_ENABLED    5
#define SRT_DS_QUICK_STOP_ACTIVE    6
#define SRT_DS_FAULT_REACTION       7
#define SRT_DS_FAULT                8

/* The state a statusword shows (SRT_DS_*). */
int32_t srt_cia402_state(uint32_t statusword);
/* The controlword that moves a drive in `state` one step towards `goal` (SRT_DS_OPERATION_
 * ENABLED, _SWITCHED_ON, _READY_TO_SWITCH_ON or _SWITCH_ON_DISABLED); from FAULT a fault
 * reset (bit 7 low first if `previous` had it high). Writes *cw; SRT_E_ARG for another goal. */
int srt_cia402_controlword(int32_t state, int32_t goal, uint32_t previous, uint32_t *cw);

/* Modes of operation (0x6060 / 0x6061) the simulated drive runs, and their 0x6502 bits */
#define SRT_MODE_IP              7        /* interpolated position (0x60C1:1, 0x60C2) */
#define SRT_MODE_CSP             8        /* cyclic synchronous position */
#define SRT_MODE_CSV             9        /* cyclic synchronous velocity */
#define SRT_MODE_CST             10       /* cyclic synchronous torque */
#define SRT_CW_IP_ENABLE         0x0010   /* controlword bit 4 in IP: enable ip mode */
#define SRT_SW_IP_ACTIVE         0x1000   /* statusword bit 12 in IP: ip mode active */
