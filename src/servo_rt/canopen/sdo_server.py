"""SDO server (expedited and segmented, CiA 301 7.2.4) on an :class:`ObjectDictionary`.

``handle(request) -> response | None``: a frame of the wrong length is counted and
dropped; everything else gets a response or an abort with the CiA 301 abort code.
Block transfer is not supported (abort 0x05040001), as many small devices do.
"""
from __future__ import annotations

from dataclasses import dataclass

from servo_rt.canopen import frames as f
from servo_rt.canopen.od import ObjectDictionary, SdoAbortError


@dataclass
class SdoServerStats:
    requests: int = 0
    aborts_sent: int = 0
    dropped: int = 0         # wrong length: counted and dropped
    client_aborts: int = 0


class SdoServer:
    def __init__(self, od: ObjectDictionary) -> None:
        self.od = od
        self.stats = SdoServerStats()
        self._mode = ""          # "", "download", "upload"
        self._index = 0
        self._sub = 0
        self._toggle = 0
        self._size: int | None = None
        self._buf = bytearray()
        self._pos = 0

    def reset(self) -> None:
        self._mode = ""
        self._buf = bytearray()
        self._pos = 0

    def _abort(self, index: int, sub: int, code: int) -> bytes:
        self.reset()
        self.stats.aborts_sent += 1
        return f.sdo_abort(index, sub, code)

    def handle(self, data: bytes) -> bytes | None:
        try:
            req = f.decode_sdo_request(data)
        except f.FrameError:
            self.stats.dropped += 1
            return None
        self.stats.requests += 1
        try:
            return self._dispatch(req)
        except SdoAbortError as exc:
            index, sub = (req.index, req.sub) if req.cs in (1, 2) else (self._index, self._sub)
            return self._abort(index, sub, exc.code)

    def _dispatch(self, req: f.SdoFrame) -> bytes | None:
        cs = req.cs
        if cs == f.CS_ABORT:
            self.stats.client_aborts += 1
            self.reset()
            return None
        if cs == f.CCS_INITIATE_DOWNLOAD:
            self.reset()
            self._index, self._sub = req.index, req.sub
            if req.expedited:
                self.od.sdo_write(req.index, req.sub, req.data)
                return f.sdo_download_response(req.index, req.sub)
            var = self.od.var(req.index, req.sub)       # abort early for a missing object
            if not var.writable:
                raise SdoAbortError(f.SdoAbort.READ_ONLY, var.name)
            if req.size is not None and req.size > 1024:
                raise SdoAbortError(f.SdoAbort.OUT_OF_MEMORY, f"{req.size} bytes")
            self._mode, self._toggle, self._size = "download", 0, req.size
            return f.sdo_download_response(req.index, req.sub)
        if cs == f.CCS_DOWNLOAD_SEGMENT:
            if self._mode != "download":
                raise SdoAbortError(f.SdoAbort.COMMAND, "segment without initiate")
            if req.toggle != self._toggle:
                raise SdoAbortError(f.SdoAbort.TOGGLE)
            self._buf += req.data
            if len(self._buf) > 1024:
                raise SdoAbortError(f.SdoAbort.OUT_OF_MEMORY)
            toggle = self._toggle
            self._toggle ^= 1
            if req.last:
                if self._size is not None and self._size != len(self._buf):
                    raise SdoAbortError(f.SdoAbort.LENGTH, f"{len(self._buf)} != {self._size}")
                self.od.sdo_write(self._index, self._sub, bytes(self._buf))
                self.reset()
            return f.sdo_download_segment_response(toggle)
        if cs == f.CCS_INITIATE_UPLOAD:
            self.reset()
            self._index, self._sub = req.index, req.sub
            value = self.od.sdo_read(req.index, req.sub)
            if 1 <= len(value) <= 4:
                return f.sdo_upload_response(req.index, req.sub, value)
            self._mode, self._toggle, self._buf, self._pos = "upload", 0, bytearray(value), 0
            return f.sdo_upload_response(req.index, req.sub, value)
        if cs == f.CCS_UPLOAD_SEGMENT:
            if self._mode != "upload":
                raise SdoAbortError(f.SdoAbort.COMMAND, "segment without initiate")
            if req.toggle != self._toggle:
                raise SdoAbortError(f.SdoAbort.TOGGLE)
            chunk = bytes(self._buf[self._pos : self._pos + 7])
            self._pos += len(chunk)
            last = self._pos >= len(self._buf)
            toggle = self._toggle
            self._toggle ^= 1
            if last:
                self.reset()
            if not chunk:   # empty string: one segment with no data is not encodable
                return f.sdo_upload_segment_response(toggle, b"\0", True)
            return f.sdo_upload_segment_response(toggle, chunk, last)
        raise SdoAbortError(f.SdoAbort.COMMAND, f"command specifier {cs}")
