"""The value in force back in a slider's number box after a bad entry, in the page.

Each viser slider has a number box beside it. Text the box cannot parse ("abc", "NaN",
"") is dropped by the page: nothing reaches the server, and the box stays blank, so it no
longer shows the value in force. The server cannot see this happen, so the repair runs in
the page: ``NUMBER_BOX_FIX`` is an HTML element (``gui.add_html``) that installs, once per
page, a listener on focus leaving an input. When the input left is a slider's number box
(an input in the same row as an element with ``role="slider"``) and its text is not a
finite number, the listener writes the slider's ``aria-valuenow`` (the value the slider
holds, which is the server's) into the box and fires an ``input`` event, so the box's own
handler takes it as typed: the box shows the value again, and the server receives the
value it already has. viser renders HTML elements with ``innerHTML``, where a
``<script>`` does not run; an image's ``onerror`` does, so the listener is installed by a
hidden image whose source does not exist.
"""

from __future__ import annotations

_SCRIPT = (
    "if(!window.__almaNumberBoxes){window.__almaNumberBoxes=true;"
    "const set=Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,'value').set;"
    "document.addEventListener('focusout',function(e){"
    "const el=e.target;if(!(el instanceof HTMLInputElement))return;"
    "const row=el.closest('.mantine-Flex-root');if(!row)return;"
    "const thumb=row.querySelector('[role=slider]');if(!thumb)return;"
    "const v=thumb.getAttribute('aria-valuenow');if(v===null)return;"
    "const t=el.value.trim();if(t!==''&amp;&amp;Number.isFinite(Number(t)))return;"
    "set.call(el,v);el.dispatchEvent(new Event('input',{bubbles:true}));"
    "},true);}"
)

NUMBER_BOX_FIX = (
    f'<img src="/__alma_number_boxes__.none" alt="" style="display:none" onerror="{_SCRIPT}">'
)
